"""The plots' numpy line drawing against the canvas library's own (tui.plot_lines)."""

import numpy as np
import pytest
from textual_hires_canvas import Canvas, HiResMode

from tui.plot_lines import draw_lines, line_dots


def _canvas(w: int, h: int) -> Canvas:
    c = Canvas(w, h)
    c._refreshes_pending = 1  # no refresh: the canvas is not on a screen
    return c


@pytest.mark.parametrize("seed", range(4))
def test_lines_set_the_same_cells_as_the_canvas_library(seed):
    """Random polylines, inside and across every edge, two styles over each other: the same
    characters and styles in every cell as the canvas's draw_hires_lines."""
    rng = np.random.default_rng(seed)
    for trial in range(60):
        w, h = int(rng.integers(5, 90)), int(rng.integers(3, 30))
        n = int(rng.integers(2, 300))
        x = rng.uniform(-5, w + 5, n)
        if trial % 2:
            x = np.sort(x)  # a time series
        y = rng.normal(h / 2, h / 2 * (1 + trial % 3), n)
        ours, theirs = _canvas(w, h), _canvas(w, h)
        for k, style in enumerate(("red", "blue")):
            segs = np.column_stack((x[:-1], y[:-1] + k, x[1:], y[1:] + k)).tolist()
            theirs.draw_hires_lines(segs, hires_mode=HiResMode.BRAILLE, style=style)
            draw_lines(ours, x, y + k, style)
        assert ours._buffer == theirs._buffer
        assert ours._styles == theirs._styles
        assert any(ch != " " for row in ours._buffer for ch in row)


def test_line_dots_are_the_canvas_bresenham_lines():
    rng = np.random.default_rng(7)
    c = _canvas(4, 4)
    seg = rng.integers(-30, 31, size=(3000, 4))
    x, y = line_dots(*seg.T)
    n = np.maximum(abs(seg[:, 2] - seg[:, 0]), abs(seg[:, 3] - seg[:, 1])) + 1
    ends = np.cumsum(n)
    for k, s in enumerate(seg.tolist()):
        got = set(zip(x[ends[k] - n[k]:ends[k]].tolist(), y[ends[k] - n[k]:ends[k]].tolist(),
                      strict=True))
        assert got == set(c._get_line_coordinates(*s))


def test_points_that_are_not_numbers_break_the_line_and_draw_nothing_there():
    c = _canvas(20, 5)
    x = np.array([0.0, 5.0, np.nan, 10.0, 15.0])
    y = np.array([2.0, 2.0, 2.0, 2.0, 2.0])
    draw_lines(c, x, y, "red")
    row = "".join(c._buffer[2])
    assert row[0:5].strip() and row[10:15].strip()
    assert row[6:10].strip() == ""
