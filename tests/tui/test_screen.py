"""The screen from fixed data: the pure formatting, and SVG snapshots at 80x24 and 120x40."""

import dataclasses
import math

from rich.console import Console

from tests.tui.screen_data import SNAPSHOT, snapshots
from tui import format as fmt
from tui.app import BoomstateTui
from tui.history import History


def text_of(renderable, width=80) -> str:
    c = Console(width=width, record=True, color_system=None)
    c.print(renderable)
    return c.export_text()


def history():
    h = History()
    for s in snapshots():
        h.add(s)
    return h


def test_history_keeps_half_a_minute_and_the_rmse_of_the_last_ten_seconds():
    h = History()
    for s in snapshots(1000):  # 50 s
        h.add(s)
    t = [r[0] for r in h.rows]
    assert 29.9 <= t[-1] - t[0] <= 30.0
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


def test_the_plot_draws_estimate_band_and_measurement_in_its_box():
    p = fmt.plot(history(), "theta1", 40, 8).plain.splitlines()
    assert len(p) == 8 and all(len(r) == 40 for r in p)
    joined = "".join(p)
    assert "●" in joined and "·" in joined and "░" in joined


def test_the_crane_is_drawn_above_the_ground_in_its_pose():
    pic = fmt.crane(SNAPSHOT, 24, 7).plain.splitlines()
    assert len(pic) == 7 and all(len(r) == 24 for r in pic)
    assert any("▁" in r for r in pic) and sum(r.count("█") for r in pic) > 10
    empty = fmt.crane(dataclasses.replace(SNAPSHOT, pose={"estimate": None, "measured": None}),
                      24, 7).plain
    assert "█" not in empty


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
