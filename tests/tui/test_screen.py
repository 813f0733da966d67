"""The screen from fixed data: the pure formatting, and SVG snapshots at 80x24 and 120x40."""

import dataclasses
import math

import numpy as np
from rich.console import Console

from tests.tui.screen_data import SNAPSHOT, snapshots
from tui import doubt
from tui import format as fmt
from tui.app import BoomstateTui
from tui.braille import BrailleCanvas
from tui.crane import MARGIN_M, draw_crane
from tui.crane import _Frame as Frame
from tui.history import History
from tui.plots import legend as plot_legend
from tui.plots import plot_data, y_limits


def text_of(renderable, width=80) -> str:
    c = Console(width=width, record=True, color_system=None)
    c.print(renderable)
    return c.export_text()


def history():
    h = History()
    for s in snapshots():
        h.add(s)
    return h


def test_history_keeps_two_minutes_and_the_rmse_of_the_last_ten_seconds():
    h = History()
    for s in snapshots(3000):  # 150 s
        h.add(s)
    t = [r[0] for r in h.rows]
    assert 119.9 <= t[-1] - t[0] <= 120.0
    t10 = h.series("theta1", 10.0)[0]
    assert 9.9 <= t10[-1] - t10[0] <= 10.0 and t10[-1] == t[-1]
    assert math.isclose(h.rmse("theta1"), 0.05, rel_tol=1e-9)  # the offset built in
    assert math.isclose(h.rmse("theta2"), 0.001, rel_tol=1e-6)
    assert math.isnan(h.rmse("omega2"))  # never measured
    h.add(dataclasses.replace(snapshots(1)[0], t_ns=0, seq=1))  # time went back: a new run
    assert len(h.rows) == 1


def test_the_state_table_shows_hidden_measurements_beside_the_estimate():
    s = snapshots()[-1]
    out = text_of(fmt.state_table(s, history()))
    line = next(x for x in out.splitlines() if x.strip().startswith("θ1"))
    assert "θ1 rad*" in line  # s1 is off: theta1 is the virtual sensor
    assert f"{s.measured_state['theta1']:+.4f}" in line
    assert f"{s.state['theta1']:+.4f}" in line and "0.0500" in line
    assert "*" not in next(x for x in out.splitlines() if x.strip().startswith("θ2"))


def test_the_state_table_shows_the_payload_and_the_mismatch():
    s = dataclasses.replace(snapshots()[-1], unknowns={"payload_kg": [243.6, 4.2],
                                                       "bias_gyro1": [-0.00278, 3e-5]},
                            mismatch=False)
    out = text_of(fmt.state_table(s, history()), width=100)
    line = next(x for x in out.splitlines() if x.strip().startswith("payload kg"))
    assert "+243.6" in line and "4.2" in line
    assert any(x.strip().startswith("gyro1 bias") and "-0.00278" in x for x in out.splitlines())
    assert "MODEL MISMATCH" not in out
    flagged = text_of(fmt.state_table(dataclasses.replace(s, mismatch=True), history()),
                      width=100)
    assert "MODEL MISMATCH" in flagged


def test_the_plot_data_is_the_window_before_the_latest_estimate_with_its_band():
    data = plot_data(history(), "theta1", 10.0)
    t, e, lo, hi, m = data
    assert t[-1] == 0.0 and -10.0 <= t[0] < -9.9
    assert np.allclose(hi - e, 0.02) and np.allclose(e - lo, 0.02)
    assert np.allclose(e - m, 0.05)  # the offset built into the data
    a, b = y_limits(e, lo, hi, m)
    assert a < min(lo.min(), m.min()) and b > max(hi.max(), e.max())
    # a diverged sigma does not flatten the lines: the axis holds them, not the band
    a2, b2 = y_limits(e, e - 1e3, e + 1e3, m)
    span = max(e.max(), m.max()) - min(e.min(), m.min())
    assert b2 - a2 < 6 * span
    assert plot_data(History(), "theta1", 10.0) is None


def test_the_plot_legend_dims_a_sensor_the_filter_does_not_use():
    assert "measured (off)" in plot_legend({"s1": False}, "theta1").plain
    assert "(off)" not in plot_legend({"s1": True}, "theta1").plain
    assert "(off)" in plot_legend({"gyro1": True, "gyro2": False}, "omega2").plain


def test_braille_dots_lines_and_labels():
    cv = BrailleCanvas(3, 2)
    assert cv.dots == (6, 8)
    cv.dot(0, 0)
    cv.dot(1, 3)
    cv.dot(99, 99)  # off the canvas: nothing
    assert cv.render().plain.splitlines()[0][0] == chr(0x2800 | 0x01 | 0x80)
    cv = BrailleCanvas(3, 2)
    cv.line(0, 7, 5, 7, "red")  # along the bottom row of dots
    row = cv.render().plain.splitlines()[1]
    assert row == chr(0x2800 | 0x40 | 0x80) * 3
    cv.label(1, 0, "ab")
    assert cv.render().plain.splitlines()[0][1:] == "ab"


def crane_dots(pic) -> int:
    return sum(bin(ord(ch) - 0x2800).count("1") for ch in pic.plain if 0x2800 <= ord(ch) < 0x2900)


def test_the_crane_shows_both_poses_and_the_payload_sized_by_its_mass():
    s = snapshots()[-1]
    pic = draw_crane(s.pose, s.unknowns["payload_kg"], 60, 16)
    lines = pic.plain.splitlines()
    assert len(lines) == 16 and all(len(r) == 60 for r in lines)
    styles = {str(sp.style) for sp in pic.spans}
    # every part of the estimated pose, the sensors' pose, the ground and the payload
    assert {"yellow", "bright_yellow", "blue", "cyan", "magenta", "green", "red"} <= styles
    empty = draw_crane(s.pose, [0.0, 1.0], 30, 8)
    heavy = draw_crane(s.pose, [400.0, 1.0], 30, 8)
    red = [sum(len(sp) for sp in p.spans if str(sp.style) == "red") for p in (empty, heavy)]
    assert red[1] > red[0]
    # an appliance that sends only the outline still gets pillar, booms and tip
    outline = draw_crane({"estimate": SNAPSHOT.pose["estimate"], "measured": None}, None,
                         30, 8)
    assert crane_dots(outline) > 30
    assert "no estimate" in draw_crane({"estimate": None, "measured": None}, None, 30, 8).plain


def test_the_crane_is_to_scale_and_fits_its_box():
    s = snapshots()[-1]
    pts = [pt for part in s.pose["estimate_parts"].values() for pt in part]
    for w, h in ((30, 8), (60, 8), (30, 30)):  # wide and tall boxes
        cv = BrailleCanvas(w, h)
        f = Frame(cv, pts)
        (x0, y0), (x1, y1) = f((0.0, 0.0)), f((1.0, 1.0))
        assert math.isclose(x1 - x0, y0 - y1)  # one scale across and up: square dots
        on = [f(p) for p in pts]
        assert all(0 <= x <= 2 * w - 1 and 0 <= y <= 4 * h - 1 for x, y in on)
        # the crane fills the box along its tighter axis, and stands on the bottom
        xs, ys = [x for x, _ in on], [y for _, y in on]
        assert max(max(xs) - min(xs) + 2 * MARGIN_M * f.k, 0) >= 0.95 * (2 * w - 1) or \
            max(ys) - min(ys) + 2 * MARGIN_M * f.k >= 0.95 * (4 * h - 1)
        assert math.isclose(max(ys) + MARGIN_M * f.k, 4 * h - 1, abs_tol=1e-6) or \
            max(ys) - min(ys) + 2 * MARGIN_M * f.k < 0.95 * (4 * h - 1)


def test_the_doubt_panel_shows_the_nis_band_the_payload_and_sensor_health():
    h = history()
    s = snapshots()[-1]
    out = text_of(doubt.doubt_panel(s, h, 30), width=30)
    assert "NIS " in out and "in band" in out and "model ok" in out
    assert "payload 244 ± 4 kg" in out
    assert any(x.startswith("s1") and "STALE" in x for x in out.splitlines())
    assert any(x.startswith("gyro2") and "900Hz" in x and "10% lost" in x
               for x in out.splitlines())
    assert any(x.startswith("s2") and "1000Hz" in x and " ok " in x for x in out.splitlines())
    flagged = text_of(doubt.doubt_panel(dataclasses.replace(s, mismatch=True), h, 30), 30)
    assert "MISMATCH" in flagged and "model ok" not in flagged
    none = dataclasses.replace(s, unknowns={})
    assert "not observable" in text_of(doubt.payload_line(none))
    assert max(len(x) for x in out.splitlines()) <= 30


def test_the_nis_sparkline_colours_by_the_chi_square_band():
    lo, hi = doubt.nis_band(2)
    assert math.isclose(lo, 0.0506, abs_tol=1e-3) and math.isclose(hi, 7.378, abs_tol=1e-2)
    spark = doubt.nis_sparkline(history(), 20)
    assert len(spark.plain) == 20
    styles = [str(sp.style) for sp in spark.spans]
    assert "green" in styles and "red" in styles  # the burst above the band
    assert doubt.nis_sparkline(History(), 5).plain == "·····"


def test_the_header_says_live_replay_or_offline():
    s = snapshots()[-1]
    assert "● live" in fmt.header(s, "/run/x.sock", True, "").plain
    assert "○ offline" in fmt.header(s, "/run/x.sock", False, "lost").plain
    r = dataclasses.replace(s, replay={"paused": True, "ended": False, "position_s": 12.3,
                                       "length_s": 40.0, "speed": 2.0})
    head = fmt.header(r, "/run/x.sock", True, "").plain
    assert "⏸ replay" in head and "12.3/40.0 s x2" in head and "live" not in head
    playing = dataclasses.replace(r, replay={**r.replay, "paused": False})
    assert "▶ replay" in fmt.header(playing, "/run/x.sock", True, "").plain
    ended = dataclasses.replace(r, replay={**r.replay, "ended": True})
    assert "■ replay ended" in fmt.header(ended, "/run/x.sock", True, "").plain


def test_controls_and_timing_say_what_is_on():
    s = snapshots()[-1]
    c = fmt.controls(s, 4096).plain
    assert "[1]s1 □" in c and "[2]s2 ■" in c and "PF 4096" in c
    t = fmt.timing(s).plain
    assert "latency p99" in t and "rec ● 20261213T020000-000 0.6 MB 0:00:07" in t
    assert max(len(line) for line in t.splitlines()) <= 80


def fixed_app():
    app = BoomstateTui(None)

    async def feed(pilot):
        for s in snapshots():
            app.show(s)
        app.redraw()
        await pilot.pause()

    return app, feed


def test_layout_at_80x24(snap_compare):
    app, feed = fixed_app()
    assert snap_compare(app, terminal_size=(80, 24), run_before=feed)


def test_layout_at_120x40(snap_compare):
    app, feed = fixed_app()
    assert snap_compare(app, terminal_size=(120, 40), run_before=feed)


def test_every_key_is_on_the_help_screen_and_in_the_command_palette():
    from tui.help import KEYS
    shown = {k for keys, _ in KEYS for k in keys.split()}
    for b in BoomstateTui.BINDINGS:
        key = b.key_display or b.key.split(",")[0]
        names = {"full_stop": ".", "left_square_bracket": "[", "right_square_bracket": "]",
                 "left": "←", "right": "→", "space": "space"}
        assert names.get(key, key) in shown, f"{key} is not on the help screen"


def test_keys_offline():
    import asyncio

    async def run():
        app, feed = fixed_app()
        async with app.run_test(size=(100, 30)) as pilot:
            await feed(pilot)
            assert app.state == "theta1" and app.window_s == 30.0
            await pilot.press("s")
            assert app.state == "omega1"
            assert "ω1" in str(app.query_one("#plot1").border_title)
            await pilot.press("s", "s", "s")
            assert app.state == "theta1"
            await pilot.press("w")
            assert app.window_s == 120.0 and "last 120 s" in str(app.query_one("#plot1")
                                                                   .border_title)
            await pilot.press("w", "w")
            assert app.window_s == 30.0
            await pilot.press("question_mark")
            await pilot.pause()
            assert type(app.screen).__name__ == "HelpScreen"
            await pilot.press("escape")
            await pilot.pause()
            assert type(app.screen).__name__ != "HelpScreen"
            titles = [c.title for c in app.get_system_commands(app.screen)]
            for b in app.BINDINGS:
                assert any(t.startswith(b.description + " [") for t in titles), b.description
            # too small a terminal: a message instead of the panels
            await pilot.resize_terminal(60, 20)
            await pilot.pause()
            assert app.screen.has_class("small")
            assert "at least 80x24" in str(app.query_one("#small").render())
            await pilot.resize_terminal(120, 40)
            await pilot.pause()
            assert not app.screen.has_class("small") and app.screen.has_class("tall")
            await pilot.press("q")

    asyncio.run(run())


def test_the_screen_runs_without_colour(monkeypatch):
    import asyncio

    monkeypatch.setenv("NO_COLOR", "1")

    async def run():
        app, feed = fixed_app()
        async with app.run_test(size=(80, 24)) as pilot:
            await feed(pilot)
            assert app.no_color
            assert "θ1" in str(app.query_one("#plot1").border_title)
            await pilot.press("q")

    asyncio.run(run())
