"""A state over time, drawn by textual-plot at braille resolution: axes with ticks, the time
axis in seconds before the latest estimate, the unit on the value axis, the estimate with its
±sigma band, the measurement (dimmed where the filter does not use that sensor), a legend.

textual-plot rather than textual-plotext: it is a native Textual widget (it draws through
Textual's compositor and themes, not by parsing a plotext ANSI string per frame), it has
braille, axis formatters and a legend, and it is kept up (a 2026 release, against 2024 for the
plotext wrapper).
"""

from __future__ import annotations

import math

import numpy as np
import textual.filter
from rich.style import Style
from rich.text import Text
from textual.containers import Grid
from textual.geometry import Region
from textual_hires_canvas import Canvas
from textual_plot import HiResMode, NumericAxisFormatter, PlotWidget
from textual_plot.plot_widget import Legend, LinePlot

from tui.history import History
from tui.plot_lines import draw_lines

#: per state: axis label, and which sensors measure it (omega2 needs both gyros)
UNIT = {"theta1": "θ1 rad", "omega1": "ω1 rad/s", "theta2": "θ2 rad", "omega2": "ω2 rad/s"}
CHANNEL = {"theta1": ("s1",), "omega1": ("gyro1",), "theta2": ("s2",),
           "omega2": ("gyro1", "gyro2")}
EST, BAND, MEAS, MEAS_OFF = "bold cyan", "blue", "yellow", "bright_black"


_monochrome_style = textual.filter.monochrome_style


def _monochrome_or_null(style: Style | None) -> Style:
    """Textual's NO_COLOR filter, for the unstyled empty segments the plot's canvas returns
    for rows beyond its size (it would raise on them)."""
    return _monochrome_style(style if style is not None else Style.null())


textual.filter.monochrome_style = _monochrome_or_null


def plot_data(hist: History, state: str, window_s: float, points: int | None = None,
              dot_s: float | None = None):
    """(t before now, estimate, lower and upper edge of the ±sigma band, measurement) as
    arrays over the window; None with no rows. ``points``: at most about so many (every k-th
    snapshot, counted from the stream's start so that the same ones stay as the window
    moves, and the latest: more than two a braille dot column only costs drawing time).
    ``dot_s``: now is the latest estimate's time rounded up to a whole dot of the time axis,
    so that a frame moves the older points by a whole dot or not at all (a frame that only
    adds the newest repaints only the rows they are in), else the latest estimate's time."""
    t, est, sig, meas = hist.series(state, window_s)
    if not t:
        return None
    step = max(1, len(t) // points) if points else 1
    first = hist.added - len(t)  # the window's first row's place in the stream
    keep = np.flatnonzero((np.arange(first, first + len(t)) % step == 0)
                          | (np.arange(len(t)) == len(t) - 1))
    ta = np.asarray(t)
    now = math.ceil(ta[-1] / dot_s) * dot_s if dot_s else ta[-1]
    e, s = np.asarray(est)[keep], np.asarray(sig)[keep]
    return (ta - now)[keep], e, e - s, e + s, np.asarray(meas, dtype=float)[keep]


def y_limits(e, lo, hi, m) -> tuple[float, float]:
    """The value axis: the estimate and measurement in view, and the band up to twice their
    spread beyond them (a diverged sigma would flatten every line)."""
    core = np.concatenate([e[np.isfinite(e)], m[np.isfinite(m)]])
    if not core.size:
        return -1.0, 1.0
    a, b = float(core.min()), float(core.max())
    span = max(b - a, 1e-4)
    band = np.concatenate([lo[np.isfinite(lo)], hi[np.isfinite(hi)]])
    if band.size:
        a = max(min(a, float(band.min())), a - 2 * span)
        b = min(max(b, float(band.max())), b + 2 * span)
    pad = 0.08 * max(b - a, 1e-4)
    return a - pad, b + pad


#: the value axis stays while what it must show fits and fills at least this share of it
#: (ticks that move every frame cannot be read, and each move redraws the labels)
KEEP_SHARE = 0.5
#: a new axis leaves this share of what it shows free on each side, for what comes next
AXIS_SLACK = 0.1


def steady_limits(last: tuple[float, float] | None, want: tuple[float, float]):
    """The value axis for ``want`` (y_limits) given the one shown: kept while ``want`` lies
    inside it and fills KEEP_SHARE of it, else ``want`` with AXIS_SLACK either side."""
    a, b = want
    if last is not None:
        la, lb = last
        if la <= a and b <= lb and b - a >= KEEP_SHARE * (lb - la):
            return last
        pad = AXIS_SLACK * (b - a)
        return a - pad, b + pad
    return want


class SecondsFormatter(NumericAxisFormatter):
    """The time axis' ticks, the last (now) with its unit: "-30 -20 -10 0 s"."""

    def get_labels_for_ticks(self, ticks):
        labels = super().get_labels_for_ticks(ticks)
        if labels:
            labels[-1] = f"{labels[-1]} s"
        return labels


class PlotCanvas(Canvas):
    """The library's canvas, its rows rendered as it renders them, but with its base style
    looked up once per change instead of once per row (Textual derives it from every
    ancestor's style: two thirds of a row's cost)."""

    _base_style: Style | None = None

    def notify_style_update(self) -> None:
        self._base_style = None
        super().notify_style_update()

    def refresh(self, *regions, **kw):
        if not self._refreshes_pending:
            self._base_style = None
        return super().refresh(*regions, **kw)

    @property
    def rich_style(self) -> Style:
        if self._base_style is None:
            self._base_style = super().rich_style
        return self._base_style


class StatePlot(PlotWidget):
    """One state's plot; ``show`` redraws it from the history. It takes no focus: its own
    keys (pan, zoom, r) would shadow the screen's."""

    can_focus = False

    def __init__(self, **kw):
        self._in_show = False
        self._axes_key, self._axes_cells = None, []  # the axes drawn last (_draw)
        self._ylim, self._ylim_of = None, None  # the value axis shown, and for what
        super().__init__(allow_pan_and_zoom=False, **kw)
        self.state = "theta1"

    def compose(self):
        """The library's widgets (PlotWidget.compose), with PlotCanvas for its canvases."""
        with Grid():
            for part in ("margin-top", "margin-left", "plot", "margin-bottom"):
                yield PlotCanvas(1, 1, id=part)
        yield Legend(id="legend")

    def on_mount(self) -> None:
        super().on_mount()
        # the value axis' label (the unit) in the one top row; the time axis' unit in its
        # last tick, so that its label row is not needed
        self.margin_top, self.margin_bottom, self.margin_left = 1, 1, 8
        self.set_x_formatter(SecondsFormatter())

    def _render_plot(self) -> None:
        """textual-plot's drawing, with each canvas refreshed once at the end, and only in the
        rows that changed (the margins mostly not at all), instead of at every pixel and label
        it writes: a row repainted costs the compositor as much as drawing it."""
        canvases = list(self.query(Canvas))
        before = [([r[:] for r in c._buffer], [r[:] for r in c._styles]) for c in canvases]
        for c in canvases:
            c._refreshes_pending += 1
        try:
            self._draw()
        finally:
            for c, (buf, sty) in zip(canvases, before, strict=True):
                c._refreshes_pending -= 1
                if not c._refreshes_pending:
                    _refresh_changed_rows(c, buf, sty)

    def _draw(self) -> None:
        """The library's drawing (its _render_plot) where the limits are set and the data are
        lines; but the axes' box, ticks and labels drawn only when they change: with the
        same limits, sizes and styles, the box's cells come from the last drawing and the
        margins stay as they are (the labels were a third of a plot's drawing)."""
        if (self._auto_x_min or self._auto_x_max or self._auto_y_min or self._auto_y_max
                or self._v_lines or not all(type(d) is LinePlot for d in self._datasets)):
            super()._render_plot()
            return
        canvas = self.query_one("#plot", Canvas)
        canvas.reset()
        for dataset in self._datasets:
            self._render_line_plot(dataset)
        margins = [self.query_one(f"#margin-{m}", Canvas)._canvas_size
                   for m in ("top", "left", "bottom")]
        key = (self._x_min, self._x_max, self._y_min, self._y_max, self._scale_rectangle,
               canvas._canvas_size, *margins, self._x_label, self._y_label,
               *(str(self.get_component_rich_style(f"plot--{c}"))
                 for c in ("axis", "tick", "label")))
        w, h = canvas._canvas_size.width, canvas._canvas_size.height
        if key == self._axes_key:
            for x, y, ch, st in self._axes_cells:
                canvas._buffer[y][x], canvas._styles[y][x] = ch, st
            return
        canvas.draw_rectangle_box(0, 0, self._scale_rectangle.width + 1,
                                  self._scale_rectangle.height + 1, thickness=2,
                                  style=key[-3])
        self._render_x_ticks()
        self._render_y_ticks()
        self._render_x_label()
        self._render_y_label()
        edge = [(x, y) for y in range(h) for x in range(w) if y in (0, h - 1) or x in (0, w - 1)]
        self._axes_cells = [(x, y, canvas._buffer[y][x], canvas._styles[y][x]) for x, y in edge]
        self._axes_key = key

    def _render_line_plot(self, dataset) -> None:
        """textual-plot's line, the same segments to the same canvas, with the data mapped to
        its pixel coordinates by one numpy expression each (the library's own formula, in
        its order of operations: the same floats) instead of a Python call per point."""
        if not dataset.hires_mode:
            super()._render_line_plot(dataset)
            return
        r = self._scale_rectangle
        x = r.x + (np.asarray(dataset.x, dtype=float) - self._x_min) * (r.right - r.x) \
            / (self._x_max - self._x_min)
        y = r.bottom + (np.asarray(dataset.y, dtype=float) - self._y_min) * (r.y - r.bottom) \
            / (self._y_max - self._y_min)
        if dataset.hires_mode == HiResMode.BRAILLE:
            draw_lines(self.query_one("#plot", Canvas), x, y, dataset.line_style)
            return
        segments = np.column_stack((x[:-1], y[:-1], x[1:], y[1:])).tolist()
        self.query_one("#plot", Canvas).draw_hires_lines(
            segments, style=dataset.line_style, hires_mode=dataset.hires_mode)

    def _rerender(self) -> None:
        """The library's: a refresh of the whole widget for each change of data or limits.
        Within ``show``, which draws the canvases itself, only the mark: the refresh would
        repaint the widget's every row (its border and background) every frame."""
        self._needs_rerender = True
        if not self._in_show:
            self.refresh()

    def show(self, hist: History, state: str, window_s: float, sensors: dict) -> None:
        self._in_show = True
        try:
            self._show(hist, state, window_s, sensors)
        finally:
            self._in_show = False
        if self._needs_rerender:  # not drawn yet (the canvases not sized): at the next update
            self.refresh()

    def _show(self, hist: History, state: str, window_s: float, sensors: dict) -> None:
        self.state = state
        self.clear()
        self.set_ylabel(UNIT[state])
        cells = max(self._scale_rectangle.width, 1)  # the time axis' width
        data = plot_data(hist, state, window_s, points=4 * max(self.size.width, 10),
                         dot_s=window_s / (2 * cells))
        self.set_xlimits(-window_s, 0.0)
        if data is None:
            return
        t, e, lo, hi, m = data
        used = all(sensors.get(c, False) for c in CHANNEL[state])
        self.plot(t, hi, line_style=BAND, hires_mode=HiResMode.BRAILLE, label="±σ")
        self.plot(t, lo, line_style=BAND, hires_mode=HiResMode.BRAILLE)
        if np.isfinite(m).any():
            self.plot(t, m, line_style=MEAS if used else MEAS_OFF,
                      hires_mode=HiResMode.BRAILLE,
                      label="measured" if used else "meas. (off)")
        self.plot(t, e, line_style=EST, hires_mode=HiResMode.BRAILLE, label="estimate")
        last = self._ylim if self._ylim_of == (state, window_s) else None
        self._ylim, self._ylim_of = steady_limits(last, y_limits(e, lo, hi, m)), (state, window_s)
        self.set_ylimits(*self._ylim)
        self.show_legend(is_visible=False)  # in the border (legend()): it would hide data
        if not self._needs_canvas_resize:
            # drawn now, not in the next screen update: drawing there dirties the canvases
            # and costs a second update of the whole screen every frame
            self._render_plot()
            self._needs_rerender = False


def _refresh_changed_rows(c: Canvas, buf: list, sty: list) -> None:
    """Refresh the rows of canvas c whose characters or styles differ from (buf, sty)."""
    if len(buf) != len(c._buffer) or any(len(a) != len(b) for a, b in zip(buf, c._buffer,
                                                                           strict=True)):
        c.refresh()
        return
    w = c._canvas_size.width
    rows = [Region(0, y, w, 1)
            for y, (a, b, s0, s1) in enumerate(zip(buf, c._buffer, sty, c._styles, strict=True))
            if a != b or s0 != s1]
    if rows:
        c.refresh(*rows)


def title(state: str, window_s: float) -> str:
    """The plot's border title: the state and the window. Its latest value and sigma are in
    the state table beside it (in the title they repainted the whole plot at every change)."""
    return f"{UNIT[state]}   last {window_s:.0f} s"


def legend(sensors: dict, state: str) -> Text:
    """The plot's legend, for its border."""
    used = all(sensors.get(c, False) for c in CHANNEL[state])
    return Text.assemble(("━", EST), " estimate ", ("━", BAND), " ±σ ",
                         ("━", MEAS if used else MEAS_OFF),
                         " measured" if used else " measured (off)")
