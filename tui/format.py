"""What the screen shows, as pure functions of a snapshot and the history (testable without a
terminal): the state table, the plots, the crane drawing, the timing and the status lines."""

from __future__ import annotations

import math

from rich.table import Table
from rich.text import Text

from appliance.core.messages import Snapshot
from tui.history import STATES, History

LABEL = {"theta1": "θ1 rad", "omega1": "ω1 r/s", "theta2": "θ2 rad", "omega2": "ω2 r/s"}
#: which sensor channel measures each state (omega2 needs both gyros)
CHANNEL = {"theta1": ("s1",), "omega1": ("gyro1",), "theta2": ("s2",),
           "omega2": ("gyro1", "gyro2")}
SENSOR_KEYS = (("1", "s1"), ("2", "s2"), ("3", "gyro1"), ("4", "gyro2"))


#: the augmented unknowns' labels and number formats
UNKNOWN_LABEL = {"payload_kg": ("payload kg", ".1f"), "force_1": ("F1 lumped N", ".0f"),
                 "force_2": ("F2 lumped N", ".0f"), "bias_gyro1": ("gyro1 bias", ".5f"),
                 "bias_gyro2": ("gyro2 bias", ".5f")}


def _f(v, fmt: str = "+.4f") -> str:
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else \
        format(v, fmt)


def state_table(snap: Snapshot, hist: History) -> Table:
    """Per state: measured (dim when that sensor is off: the hidden truth beside the virtual
    sensor), estimate, ±sigma, residual, RMSE against the measurement over the last 10 s."""
    t = Table(expand=True, box=None, pad_edge=False, header_style="bold")
    for name, just in (("state", "left"), ("meas", "right"), ("estimate", "right"),
                       ("±σ", "right"), ("resid", "right"), ("rmse10s", "right")):
        t.add_column(name, justify=just, no_wrap=True, overflow="crop")
    on = snap.sensors
    for s in STATES:
        used = all(on.get(c, False) for c in CHANNEL[s])
        m, e = snap.measured_state.get(s), snap.state.get(s)
        res = m - e if m is not None and e is not None else None
        meas = Text(_f(m), style="" if used else "dim")
        t.add_row(LABEL[s] + ("" if used else "*"), meas, _f(e), _f(snap.sigma.get(s),
                  ".4f"), _f(res), _f(hist.rmse(s), ".4f"))
    for name, (v, sg) in (snap.unknowns or {}).items():  # payload, forces, gyro biases
        label, fmt = UNKNOWN_LABEL.get(name, (name, ".4g"))
        t.add_row(label, "—", _f(v, "+" + fmt), _f(sg, fmt), "—", "—")
    t.caption = "* sensor off: the filter does not see it"
    if snap.mismatch:
        t.caption = Text("MODEL MISMATCH: the model no longer explains the data; sigmas "
                         "widened", style="bold red")
    t.caption_justify = "left"
    return t


def plot(hist: History, state: str, width: int, height: int) -> Text:
    """A character plot of the estimate (●), its ±sigma band (░) and the measurement (·)."""
    width, height = max(width, 10), max(height, 3)
    t, est, sig, meas = hist.series(state)
    canvas = [[" "] * width for _ in range(height)]
    styles = [[""] * width for _ in range(height)]
    vals = [v for v in est + meas if math.isfinite(v)]
    if not t or not vals:
        return Text("\n".join("".join(r) for r in canvas))
    lo, hi = min(vals), max(vals)
    if hi - lo < 1e-3:
        lo, hi = lo - 5e-4, hi + 5e-4
    pad = 0.05 * (hi - lo)
    lo, hi = lo - pad, hi + pad
    t0, t1 = t[0], max(t[-1], t[0] + 1e-9)

    def col(x: float) -> int:
        return min(width - 1, int((x - t0) / (t1 - t0) * (width - 1)))

    def row(v: float) -> int:
        return min(height - 1, max(0, int(round((hi - v) / (hi - lo) * (height - 1)))))

    for k in range(len(t)):
        c = col(t[k])
        if math.isfinite(est[k]) and math.isfinite(sig[k]):
            for r in range(row(est[k] + sig[k]), row(est[k] - sig[k]) + 1):
                canvas[r][c], styles[r][c] = "░", "blue"
    for k in range(len(t)):
        c = col(t[k])
        if math.isfinite(meas[k]):
            canvas[row(meas[k])][c], styles[row(meas[k])][c] = "·", "yellow"
    for k in range(len(t)):
        c = col(t[k])
        if math.isfinite(est[k]):
            canvas[row(est[k])][c], styles[row(est[k])][c] = "●", "bold cyan"
    return _to_text(canvas, styles)


def _to_text(canvas: list[list[str]], styles: list[list[str]]) -> Text:
    out = Text()
    for r, (chars, st) in enumerate(zip(canvas, styles, strict=True)):
        for ch, style in zip(chars, st, strict=True):
            out.append(ch, style or None)
        if r < len(canvas) - 1:
            out.append("\n")
    return out


def plot_title(hist: History, state: str) -> str:
    t, est, _, _ = hist.series(state)
    span = t[-1] - t[0] if len(t) > 1 else 0.0
    last = est[-1] if est else math.nan
    return f"{LABEL[state]} {_f(last)}  {span:.0f} s: ● est ░ ±σ · meas"


def _line(canvas, styles, p, q, ch, style, scale):
    (x0, y0), (x1, y1) = scale(p), scale(q)
    n = max(abs(x1 - x0), abs(y1 - y0), 1)
    for i in range(n + 1):
        x = round(x0 + (x1 - x0) * i / n)
        y = round(y0 + (y1 - y0) * i / n)
        if 0 <= y < len(canvas) and 0 <= x < len(canvas[0]):
            canvas[y][x], styles[y][x] = ch, style


def crane(snap: Snapshot | None, width: int, height: int) -> Text:
    """The crane in the boom plane: the estimated pose (█), the pose the cylinder sensors give
    (·, where both are measured), the ground."""
    width, height = max(width, 12), max(height, 4)
    canvas = [[" "] * width for _ in range(height)]
    styles = [[""] * width for _ in range(height)]
    # the boom plane from -1 to 6 m across and -2.5 to 3.5 m up; a cell is twice as high as
    # wide, so the drawing keeps its proportions when the box allows it
    x_lo, x_hi, y_lo, y_hi = -1.0, 6.0, -2.5, 3.5
    sx = (width - 1) / (x_hi - x_lo)
    sy = (height - 1) / (y_hi - y_lo)

    def scale(pt):
        return round((pt[0] - x_lo) * sx), round((y_hi - pt[1]) * sy)

    gy = scale((0.0, 0.0))[1]
    if 0 <= gy < height:
        for x in range(width):
            canvas[gy][x], styles[gy][x] = "▁", "green"
    pose = (snap.pose if snap is not None else None) or {}
    for key, ch, style in (("measured", "·", "yellow"), ("estimate", "█", "bold cyan")):
        pts = pose.get(key)
        if not pts:
            continue
        for a, b in zip(pts, pts[1:], strict=False):
            _line(canvas, styles, a, b, ch, style, scale)
    return _to_text(canvas, styles)


def timing(snap: Snapshot) -> Text:
    """Two lines: compute time, latency, rates, misses, backlog and drops; then the observer
    and the recording."""
    t, r, c = snap.timing, snap.rates, snap.counters
    lp = snap.loop
    drops = c["malformed"] + c["late"] + c["overflows"] + lp["bad_time"]
    obs = snap.observer
    name = "PF " + str(obs.get("particles")) if obs["observer"] == "pf" else "UKF"
    out = Text.assemble(
        ("compute ", "bold"), f"p50 {_f(t['compute_p50_us'], '.0f')} p99 "
        f"{_f(t['compute_p99_us'], '.0f')} µs  ",
        ("latency ", "bold"), f"p99 {_f(t['latency_p99_us'], '.0f')} µs  ",
        ("in ", "bold"), f"{r['input_rate_hz']:.0f} Hz  ",
        ("rtf ", "bold"), f"{r['realtime_factor']:.2f}  ",
        ("late ", "bold"), f"{t['deadline_misses']}\n",
        ("backlog ", "bold"), f"{snap.backlog} ",
        ("drops ", "bold"), f"{drops} ",
        ("gaps ", "bold"), f"{c['gaps']} ",
        ("obs ", "bold"), f"{name} {obs.get('backend', '')} ",
        ("rec ", "bold"))
    rec = snap.recording
    if rec.get("failed"):
        out.append(f"✖ failed: {str(rec['failed'])[:48]} (retrying)", "bold red")
    elif rec.get("recording"):
        name = (rec.get("file") or "").rsplit("/", 1)[-1]
        name = name.removeprefix("boomstate-").removesuffix(".mcap")
        out.append(f"● {name} {rec['bytes'] / 1e6:.1f} MB {_clock(rec['duration_s'])}", "red")
    else:
        out.append("off" if rec.get("configured", True) else "not configured", "dim")
    return out


def controls(snap: Snapshot, pf_particles: int) -> Text:
    """The sensor toggles (■ on, □ off, ! stale) and the observer choice."""
    out = Text()
    on = snap.sensors
    stale = set(snap.stale)
    out.append("sensors ", "bold")
    for key, ch in SENSOR_KEYS:
        mark, style = ("■", "bold green") if on.get(ch) else ("□", "dim")
        out.append(f"[{key}]{ch} ", None)
        out.append(mark + (" !" if ch in stale else "") + "  ", style)
    obs = snap.observer
    out.append(" observer ", "bold")
    out.append("[u]UKF", "reverse" if obs["observer"] == "ukf" else None)
    out.append(" ")
    out.append(f"[p]PF {pf_particles}", "reverse" if obs["observer"] == "pf" else None)
    return out


def _clock(s: float) -> str:
    s = int(s)
    return f"{s // 3600:d}:{s // 60 % 60:02d}:{s % 60:02d}"


def replay_line(r: dict) -> str:
    """The replay's place and pace: "REPLAY ⏸ 12.3/40.0 s x1" (space ⏯ . step [ ] speed ←→)."""
    mark = "end" if r["ended"] else ("⏸" if r["paused"] else "▶")
    return (f"REPLAY {mark} {r['position_s']:.1f}/{r['length_s']:.1f} s x{r['speed']:g} "
            "(space . [ ] ← →)")
