"""The crane in the boom plane, to scale, at braille resolution: the pillar, the main boom, the
jib, both cylinders and the four-bar's links, the payload at the tip sized by its estimated
mass. The estimated pose is solid and in colour; the pose the cylinder position sensors give
(where both are read) is drawn behind it, thin and in a second colour, so that where the two
disagree both are seen."""

from __future__ import annotations

import math

from rich.text import Text

from tui.braille import BrailleCanvas

#: the drawing's margin around the crane (m), and the least span it shows (m)
MARGIN_M, MIN_SPAN_M = 0.35, 2.5
#: part: (style of the estimated pose, drawn thick)
PARTS = {"pillar": ("bright_black", True), "boom": ("yellow", True), "jib": ("bright_yellow", True),
         "lift": ("blue", False), "tilt": ("cyan", False), "links": ("white", False)}
MEASURED_STYLE = "magenta"
GROUND_STYLE = "green"
PAYLOAD_STYLE = "red"
#: the payload's disc: this radius (m) at PAYLOAD_REF_KG, growing with the cube root of mass
PAYLOAD_R_M, PAYLOAD_REF_KG = 0.28, 250.0


#: the picture's box stays while the crane fits in it and spans this share of it both ways
#: (a box refitted every frame rescales the whole picture, pillar and ground with it: each
#: frame repainted every row, and a picture that breathes is harder to read)
KEEP_SHARE = 0.75
#: a new box leaves this share of the crane's span free to each side (below: the ground)
BOX_SLACK = 0.08


def steady_box(last: tuple | None, want: tuple) -> tuple:
    """The world box (x_lo, x_hi, y_lo, y_hi) for ``want`` given the one shown: kept while
    ``want`` lies in it and spans KEEP_SHARE of it on both axes, else ``want`` widened by
    BOX_SLACK across and upwards (the ground stays on the bottom)."""
    x_lo, x_hi, y_lo, y_hi = want
    if last is None:
        return want
    lx0, lx1, ly0, ly1 = last
    if (lx0 <= x_lo and x_hi <= lx1 and ly0 <= y_lo and y_hi <= ly1
            and x_hi - x_lo >= KEEP_SHARE * (lx1 - lx0)
            and y_hi - y_lo >= KEEP_SHARE * (ly1 - ly0)):
        return last
    dx, dy = BOX_SLACK * (x_hi - x_lo), BOX_SLACK * (y_hi - y_lo)
    return x_lo - dx, x_hi + dx, y_lo, y_hi + dy


class _Frame:
    """World (m) to dots: one scale for both axes (braille dots are about square), fitted to
    the points (the crane in both poses, the ground under the pillar), centred across and
    standing on the box's bottom."""

    def __init__(self, cv: BrailleCanvas, pts: list, last: tuple | None = None):
        """last: the world box (x_lo, x_hi, y_lo, y_hi), m, the picture had (steady_box)."""
        w, h = cv.dots
        xs, ys = [p[0] for p in pts], [p[1] for p in pts]
        x_lo, x_hi = min(xs) - MARGIN_M, max(xs) + MARGIN_M
        y_lo, y_hi = min(ys) - MARGIN_M, max(ys) + MARGIN_M
        for lo, hi, axis in ((x_lo, x_hi, 0), (y_lo, y_hi, 1)):
            if hi - lo < MIN_SPAN_M:
                mid = (lo + hi) / 2
                lo, hi = mid - MIN_SPAN_M / 2, mid + MIN_SPAN_M / 2
            if axis == 0:
                x_lo, x_hi = lo, hi
            else:
                y_lo, y_hi = lo, hi
        self.box = x_lo, x_hi, y_lo, y_hi = steady_box(last, (x_lo, x_hi, y_lo, y_hi))
        self.k = min((w - 1) / (x_hi - x_lo), (h - 1) / (y_hi - y_lo))
        self.x_lo = x_lo - ((w - 1) / self.k - (x_hi - x_lo)) / 2
        self.y_hi = y_lo + (h - 1) / self.k  # the ground low in the box, the sky above
        self.width_m = (w - 1) / self.k

    def __call__(self, p) -> tuple[float, float]:
        return (p[0] - self.x_lo) * self.k, (self.y_hi - p[1]) * self.k


def _parts(pose: dict | None, key: str) -> dict | None:
    """The pose's parts (the appliance's crane_lines), or the four-point outline of an
    appliance that sends no parts (pillar foot, O1, O2, tip) as pillar, boom and jib."""
    if not pose:
        return None
    parts = pose.get(f"{key}_parts")
    if parts:
        return parts
    pts = pose.get(key)
    if not pts or len(pts) < 4:
        return None
    return {"pillar": pts[0:2], "boom": pts[1:3], "jib": pts[2:4], "tip": [pts[3]]}


def payload_radius_m(payload_kg: float | None) -> float:
    """The payload disc's radius: a small hook without a load, a log's size with one."""
    if payload_kg is None or not math.isfinite(payload_kg) or payload_kg < 10.0:
        return 0.08
    return PAYLOAD_R_M * (payload_kg / PAYLOAD_REF_KG) ** (1 / 3)


def _points(*poses) -> list:
    return [pt for parts in poses if parts for pts in parts.values() for pt in pts]


def draw_crane(pose: dict | None, payload: list | None, width: int, height: int) -> Text:
    """The crane picture (crane_canvas) as rich text."""
    return crane_canvas(pose, payload, width, height).render()


def crane_canvas(pose: dict | None, payload: list | None, width: int,
                 height: int, last_box: tuple | None = None) -> BrailleCanvas:
    """The crane picture in width x height cells, fitted to the crane (a bar of one metre
    at the top left gives the scale). pose: the snapshot's; payload: its [kg, sigma]
    estimate or None; last_box: the world box of the picture before (steady_box), which
    the canvas's ``box`` gives."""
    cv = BrailleCanvas(max(width, 4), max(height, 2))
    cv.box = None
    measured, estimated = _parts(pose, "measured"), _parts(pose, "estimate")
    pts = _points(measured, estimated)
    if not estimated or not pts:
        cv.label(1, 0, "no estimate yet", "dim")
        return cv
    kg = payload[0] if payload else None
    r_m = payload_radius_m(kg)
    tip = estimated["tip"][0] if estimated.get("tip") else None
    if tip is not None:
        pts = [*pts, (tip[0], tip[1] - 2 * r_m)]
    pts.append((pts[0][0], 0.0))
    f = _Frame(cv, pts, last_box)
    cv.box = f.box
    w, h = cv.dots
    _, gy = f((0.0, 0.0))
    cv.line(0, gy, w - 1, gy, GROUND_STYLE)
    for parts, solid in ((measured, False), (estimated, True)):
        if not parts:
            continue
        for name, (style, thick) in PARTS.items():
            pts = parts.get(name) or []
            for a, b in zip(pts, pts[1:], strict=False):
                (x0, y0), (x1, y1) = f(a), f(b)
                cv.line(x0, y0, x1, y1, style if solid else MEASURED_STYLE, thick and solid)
    if tip is not None:
        tx, ty = f(tip)
        r = r_m * f.k
        cv.circle(tx, ty + r, r, PAYLOAD_STYLE)
    if f.k >= 4:  # a metre is at least two cells wide: the scale bar, top left
        cv.line(0, 0, f.k, 0, "white")
        cv.label(int(f.k / 2) + 1, 0, "1 m", "dim")
    return cv


def legend(pose: dict | None) -> Text:
    """The border's legend: which colour is which pose."""
    out = Text.assemble(("━", "yellow"), " estimate ")
    if _parts(pose, "measured"):
        out.append_text(Text.assemble(("━", MEASURED_STYLE), " sensors"))
    return out
