"""A braille canvas as a pure function of what is drawn on it: every terminal cell holds a 2 x 4
grid of dots (U+2800..U+28FF), so lines are drawn at twice the columns and four times the
rows of the screen. Each cell takes the style of the last layer that set a dot in it (a cell
has one colour), so what is drawn last stands in front.

Lines are rasterised with numpy, and the text is built in runs of one style: the screen
redraws this ten times a second, and a dot at a time in Python took 15 ms a frame.
"""

from __future__ import annotations

import functools
import itertools
import math

import numpy as np
from rich.segment import Segment
from rich.style import Style
from rich.text import Text
from textual.strip import Strip

#: the dot bit of (column 0..1, row 0..3) in a braille cell
DOT = np.array([[0x01, 0x02, 0x04, 0x40], [0x08, 0x10, 0x20, 0x80]], dtype=np.int32)
BLANK = 0x2800


class BrailleCanvas:
    """width x height cells, (2 width) x (4 height) dots; dot (0, 0) at the top left."""

    def __init__(self, width: int, height: int):
        self.width, self.height = width, height
        self.bits = np.zeros((height, width), dtype=np.int32)
        self.style_of = np.full((height, width), -1, dtype=np.int32)  # index into styles
        self.styles: list[str | None] = []
        self.text: dict[tuple[int, int], tuple[str, str | None]] = {}
        self._pending: tuple | None = None  # (style, xs, ys) not yet set (dots_at)

    @property
    def dots(self) -> tuple[int, int]:
        return 2 * self.width, 4 * self.height

    def _style(self, style: str | None) -> int:
        if style not in self.styles:
            self.styles.append(style)
        return self.styles.index(style)

    def dots_at(self, x: np.ndarray, y: np.ndarray, style: str | None = None) -> None:
        """Set the dots nearest the points (x, y) in dot units; those outside, nothing.
        Calls of one style in a row are set together (the same dots and styles: a cell
        takes the last style that set a dot in it), when the picture is read."""
        if self._pending and self._pending[0] != style:
            self._flush()
        if not self._pending:
            self._pending = (style, [], [])
        self._pending[1].append(x)
        self._pending[2].append(y)

    def _flush(self) -> None:
        if not self._pending:
            return
        style, xs, ys = self._pending
        self._pending = None
        self._set_dots(np.concatenate(xs), np.concatenate(ys), style)

    def _set_dots(self, x: np.ndarray, y: np.ndarray, style: str | None) -> None:
        ok = np.isfinite(x) & np.isfinite(y)
        i, j = np.rint(x[ok]).astype(np.int64), np.rint(y[ok]).astype(np.int64)
        inside = (i >= 0) & (i < 2 * self.width) & (j >= 0) & (j < 4 * self.height)
        i, j = i[inside], j[inside]
        if not i.size:
            return
        r, c = j // 4, i // 2
        np.bitwise_or.at(self.bits, (r, c), DOT[i % 2, j % 4])
        self.style_of[r, c] = self._style(style)

    def dot(self, x: float, y: float, style: str | None = None) -> None:
        self.dots_at(np.array([x], float), np.array([y], float), style)

    def line(self, x0: float, y0: float, x1: float, y1: float, style: str | None = None,
             thick: bool = False) -> None:
        """A straight line between two points in dot units (thick: two dots wide)."""
        if not all(math.isfinite(v) for v in (x0, y0, x1, y1)):
            return
        n = int(max(abs(x1 - x0), abs(y1 - y0), 1.0)) * 2
        if n > 100_000:  # a point far off the canvas: nothing sensible to draw
            return
        s = np.linspace(0.0, 1.0, n + 1)
        x, y = x0 + (x1 - x0) * s, y0 + (y1 - y0) * s
        if thick:
            x, y = np.concatenate([x, x + 1, x]), np.concatenate([y, y, y + 1])
        self.dots_at(x, y, style)

    def circle(self, x: float, y: float, r: float, style: str | None = None) -> None:
        """A disc of radius r dots centred on (x, y)."""
        rr = max(r, 0.5)
        k = np.arange(int(-rr) - 1, int(rr) + 2)
        i, j = np.meshgrid(k, k)
        inside = np.hypot(i, j) <= rr
        self.dots_at(x + i[inside].astype(float), y + j[inside].astype(float), style)

    def label(self, col: int, row: int, s: str, style: str | None = None) -> None:
        """Text written over the dots, one character per cell from (col, row)."""
        for k, ch in enumerate(s):
            if 0 <= col + k < self.width and 0 <= row < self.height:
                self.text[(col + k, row)] = (ch, style)

    def rows(self):
        """Per row, its runs of one style: [(text, style)]."""
        self._flush()
        codes = self.bits + BLANK
        style_of = self.style_of.copy()
        for (c, r), (ch, st) in self.text.items():
            codes[r, c], style_of[r, c] = ord(ch), self._style(st)
        styles = [*self.styles, None]  # index -1: no style
        text = codes.astype("<u4").tobytes().decode("utf-32-le")
        w = self.width
        for r in range(self.height):
            line = text[r * w:(r + 1) * w]
            cuts = [0, *(np.flatnonzero(np.diff(style_of[r])) + 1).tolist(), w]
            yield [(line[a:b], styles[style_of[r, a]]) for a, b in itertools.pairwise(cuts)]

    def render(self) -> Text:
        out = Text()
        for r, runs in enumerate(self.rows()):
            for chunk, style in runs:
                out.append(chunk, style)
            if r < self.height - 1:
                out.append("\n")
        return out

    def strips(self) -> list[Strip]:
        """The rows as Textual strips (a widget's render_line), one segment a run: the
        picture without Textual's conversion of rich text, a third of its cost."""
        out = []
        for runs in self.rows():
            segs = [Segment(chunk, _rich_style(style)) for chunk, style in runs]
            out.append(Strip(segs, self.width))
        return out


@functools.lru_cache(maxsize=64)
def _rich_style(style: str | None) -> Style:
    return Style.parse(style) if style else Style.null()
