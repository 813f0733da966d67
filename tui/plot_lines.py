"""A plot's lines onto textual-hires-canvas's canvas at braille resolution, by numpy: the
pixels the canvas's own ``draw_hires_lines`` sets (its clipping, its Bresenham lines, its
braille characters, a cell taking the last line's character and style), without its Python
call per point. Drawing four lines of two plots that way took a third of the screen's time at
10 Hz; a test draws random segments both ways and compares the canvases cell by cell.
"""

from __future__ import annotations

import numpy as np
from textual_hires_canvas import Canvas
from textual_hires_canvas.hires import HiResMode, pixels

#: the braille character of each 8-bit pattern of dots, bit oy * 2 + ox for the dot at column
#: ox (0..1) and row oy (0..3) of a cell, from the canvas's own table
BRAILLE = [pixels[HiResMode.BRAILLE][tuple((k >> b) & 1 for b in range(8))] for k in range(256)]


def _clipped(canvas: Canvas, seg: np.ndarray) -> np.ndarray:
    """The segments (n, 4) clipped to the canvas as the canvas clips them (Cohen-Sutherland,
    its own code for the few that cross an edge); those wholly outside dropped."""
    w, h = canvas._canvas_region.width - 1, canvas._canvas_region.height - 1
    x, y = seg[:, 0::2], seg[:, 1::2]
    inside = ((x >= 0) & (x <= w) & (y >= 0) & (y <= h)).all(axis=1)
    if inside.all():
        return seg
    out = [canvas._clip_line_cohen_sutherland(*map(float, s)) for s in seg[~inside]]
    kept = [seg[inside]] + [np.array([c]) for c in out if c is not None]
    return np.concatenate(kept)


def line_dots(hx0: np.ndarray, hy0: np.ndarray, hx1: np.ndarray, hy1: np.ndarray):
    """Every dot of the Bresenham line of each integer segment (the canvas's
    ``_get_line_coordinates``, in closed form: along the longer axis one dot a step, across
    it the nearest, halves rounded up)."""
    a, b = np.abs(hx1 - hx0), np.abs(hy1 - hy0)
    sx, sy = np.where(hx1 >= hx0, 1, -1), np.where(hy1 >= hy0, 1, -1)
    n = np.maximum(a, b) + 1
    seg = np.repeat(np.arange(n.size), n)
    i = np.arange(seg.size) - np.repeat(np.cumsum(n) - n, n)  # the step along each segment
    a, b, sx, sy = a[seg], b[seg], sx[seg], sy[seg]
    xmajor = a >= b
    major, minor = np.where(xmajor, a, b), np.where(xmajor, b, a)
    across = (2 * i * minor + major) // np.maximum(2 * major, 1)
    x = hx0[seg] + sx * np.where(xmajor, i, across)
    y = hy0[seg] + sy * np.where(xmajor, across, i)
    return x, y


def draw_lines(canvas: Canvas, x: np.ndarray, y: np.ndarray, style: str) -> None:
    """The polyline through the points (x, y) in the canvas's cell coordinates (floats), at
    braille resolution, as ``canvas.draw_hires_lines`` of its segments would draw it. The
    canvas is not refreshed (the plot refreshes the rows that changed once it is drawn)."""
    seg = np.column_stack((x[:-1], y[:-1], x[1:], y[1:])).astype(float)
    seg = seg[np.isfinite(seg).all(axis=1)]
    w, h = canvas._canvas_region.width, canvas._canvas_region.height
    if not len(seg) or w <= 0 or h <= 0:
        return
    seg = _clipped(canvas, seg)
    if not len(seg):
        return
    # the canvas's floor(x * 2), floor(y * 4) of the clipped ends
    hx = np.floor(seg[:, 0::2] * 2.0).astype(np.int64)
    hy = np.floor(seg[:, 1::2] * 4.0).astype(np.int64)
    dx, dy = line_dots(hx[:, 0], hy[:, 0], hx[:, 1], hy[:, 1])
    cx, cy = dx // 2, dy // 4
    ok = (cx >= 0) & (cx < w) & (cy >= 0) & (cy < h)
    cx, cy, dx, dy = cx[ok], cy[ok], dx[ok], dy[ok]
    bits = np.zeros((h, w), dtype=np.int64)
    np.bitwise_or.at(bits, (cy, cx), 1 << ((dy % 4) * 2 + dx % 2))
    rows, cols = np.nonzero(bits)
    buf, sty = canvas._buffer, canvas._styles
    for r, c, k in zip(rows.tolist(), cols.tolist(), bits[rows, cols].tolist(),
                         strict=True):
        buf[r][c] = BRAILLE[k]
        sty[r][c] = style
