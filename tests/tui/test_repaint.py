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
            for k, s in enumerate(data[:-6]):  # frames along the way, as at 10 Hz
                app.show(s)
                if k % 2:
                    app.redraw()
            app.redraw()  # both halves of the numbers' 5 Hz
            await pilot.pause()
            app.redraw()
            app.redraw()
            assert _dirty(app) == {}
            for s in data[-6:]:  # 0.3 s later: more than a dot of the time axis; the booms
                app.show(s)  # move, s1 goes stale
            app.redraw()
            app.redraw()
            dirty = _dirty(app)
            crane_rows = app.query_one("#crane").content_size.height
            await pilot.pause()
            return dirty, crane_rows

    dirty, crane_rows = asyncio.run(run())
    assert {"crane", "plot", "states", "doubt"} <= set(dirty)
    assert "timing" not in dirty  # the same timing figures
    # the crane in the rows that changed, not whole: its box and ground stay
    assert dirty["crane"] < crane_rows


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


def test_the_crane_picture_keeps_its_box_while_the_crane_fits_it():
    from tui.crane import BOX_SLACK, steady_box

    assert steady_box(None, (0.0, 4.0, -0.3, 3.0)) == (0.0, 4.0, -0.3, 3.0)
    last = (0.0, 4.0, -0.3, 3.0)
    assert steady_box(last, (0.2, 3.9, -0.3, 2.8)) == last  # the jib folded in a little
    x0, x1, y0, y1 = steady_box(last, (0.0, 4.6, -0.3, 3.0))  # reaching out beyond it
    assert (x0, y0) == (-BOX_SLACK * 4.6, -0.3) and x1 > 4.6 and y1 > 3.0  # ground stays
    assert steady_box(last, (1.0, 2.5, -0.3, 3.0)) != last  # folded to under 3/4: refitted
