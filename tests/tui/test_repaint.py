"""What a frame repaints: only what changed (the screen's cost is the rows it repaints)."""

import asyncio

from tests.tui.screen_data import snapshots
from tui.app import BoomstateTui
from tui.panel import TextPanel
from tui.plots import AXIS_SLACK, steady_limits


def _dirty(app) -> dict:
    """Each widget with rows waiting to be repainted, and how many rows."""
    out = {}
    for w in app.screen.query("*"):
        rows = {y for r in w._repaint_regions for y in r.line_range}
        if rows:
            out[w.id or type(w).__name__] = len(rows)
    return out


def test_the_value_axis_stays_while_the_data_fill_half_of_it():
    assert steady_limits(None, (0.0, 1.0)) == (0.0, 1.0)
    assert steady_limits((0.0, 1.0), (0.2, 0.8)) == (0.0, 1.0)  # inside, 60 %: kept
    lo, hi = steady_limits((0.0, 1.0), (0.4, 0.8))  # inside but 40 %: a new axis
    assert (lo, hi) == (0.4 - AXIS_SLACK * 0.4, 0.8 + AXIS_SLACK * 0.4)
    lo, hi = steady_limits((0.0, 1.0), (0.5, 1.2))  # beyond it: a new axis, slack either side
    assert lo < 0.5 and hi > 1.2


def test_a_frame_with_nothing_new_repaints_nothing_and_a_new_one_only_what_moved():
    async def run():
        app = BoomstateTui(None)
        data = snapshots()
        async with app.run_test(size=(120, 40)) as pilot:
            for s in data[:-1]:
                app.show(s)
            app.redraw()
            app.redraw()  # both halves of the numbers' 5 Hz
            await pilot.pause()
            app.redraw()
            app.redraw()
            assert _dirty(app) == {}
            app.show(data[-1])  # 50 ms later: the booms move, s1 goes stale
            app.redraw()
            app.redraw()
            dirty = _dirty(app)
            await pilot.pause()
            return dirty

    dirty = asyncio.run(run())
    assert {"crane", "plot", "states", "doubt"} <= set(dirty)
    assert "controls" not in dirty and "timing" not in dirty
    # the plots and the crane in the rows that changed, not whole
    assert dirty["crane"] < 15


def test_a_panel_repaints_the_lines_that_changed():
    async def run():
        app = BoomstateTui(None)
        async with app.run_test(size=(120, 40)) as pilot:
            p = app.query_one("#timing", TextPanel)
            p.update("first line\nsecond line")
            await pilot.pause()
            p.update("first line\nsecond line, changed")
            rows = {y for r in p._repaint_regions for y in r.line_range}
            offset = p.content_offset.y
            await pilot.pause()
            return rows, offset, str(p.render())

    rows, offset, text = asyncio.run(run())
    assert rows == {1 + offset}
    assert text == "first line\nsecond line, changed"
