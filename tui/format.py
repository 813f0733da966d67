"""What the screen shows, as pure functions of a snapshot and the history (testable without a
terminal): the header, the state table, the timing and the status lines (the plots: tui.plots;
the crane: tui.crane; the doubt panel: tui.doubt)."""

from __future__ import annotations

import math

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
                 "bias_gyro2": ("gyro2 bias", ".5f"), "wear_1": ("lift wear", ".2f"),
                 "wear_2": ("tilt wear", ".2f")}


def _f(v, fmt: str = "+.4f") -> str:
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else \
        format(v, fmt)


#: the state table's columns: (heading, width); the first left-aligned, the rest right
COLUMNS = (("state", 10), ("meas", 8), ("est", 9), ("±σ", 8), ("resid", 8), ("rmse10s", 8))
#: narrower than this the residual (meas - est, there to read off) is left out
FULL_WIDTH = sum(w for _, w in COLUMNS)
NARROW = tuple(c for c in COLUMNS if c[0] != "resid")


def _row(cells, columns, styles=None) -> Text:
    out = Text(no_wrap=True, overflow="crop")
    keep = [c[0] for c in columns]
    named = dict(zip([c[0] for c in COLUMNS], cells, strict=True))
    for k, name in enumerate(keep):
        w = columns[k][1]
        text = named[name].ljust(w) if k == 0 else named[name].rjust(w)
        out.append(text[:w] if k == 0 else text[-w:], (styles or {}).get(name))
    return out


def state_table(snap: Snapshot, hist: History, width: int = FULL_WIDTH) -> Text:
    """Per state: measured (dim when that sensor is off: the hidden truth beside the virtual
    sensor), estimate, ±sigma, residual, RMSE against the measurement over the last 10 s;
    then the augmented unknowns. Plain text in fixed columns (a rich Table costs ten times
    as much to draw, ten times a second), for a box ``width`` cells wide."""
    cols = COLUMNS if width >= FULL_WIDTH else NARROW
    lines = [_row([h for h, _ in COLUMNS], cols, {h: "bold" for h, _ in COLUMNS})]
    on = snap.sensors
    for s in STATES:
        used = all(on.get(c, False) for c in CHANNEL[s])
        m, e = snap.measured_state.get(s), snap.state.get(s)
        res = m - e if m is not None and e is not None else None
        lines.append(_row([LABEL[s] + ("" if used else "*"), _f(m), _f(e),
                           _f(snap.sigma.get(s), ".4f"), _f(res), _f(hist.rmse(s), ".4f")],
                          cols, None if used else {"meas": "dim"}))
    for name, (v, sg) in (snap.unknowns or {}).items():  # payload, forces, gyro biases
        label, fmt = UNKNOWN_LABEL.get(name, (name, ".4g"))
        lines.append(_row([label, "—", _f(v, "+" + fmt), _f(sg, fmt), "—", "—"], cols))
    if snap.mismatch:
        lines.append(Text("MODEL MISMATCH: the model no longer explains the data; sigmas "
                          "widened", style="bold red"))
    else:
        lines.append(Text("* sensor off: the filter does not see it", style="dim"))
    out = Text("\n", no_wrap=True, overflow="crop").join(lines)
    out.no_wrap, out.overflow = True, "crop"
    return out


def header(snap: Snapshot | None, socket_path: str | None, connected: bool,
           message: str) -> Text:
    """The top line: live, replay (playing or paused, place, speed) or offline; the source,
    sensor time and sequence; the health; the last message."""
    if not socket_path:
        mode = ("—", "dim")
    elif not connected:
        mode = ("○ offline", "bold red")
    elif snap is not None and snap.replay is not None:
        r = snap.replay
        mode = ("■ replay ended" if r["ended"] else "⏸ replay" if r["paused"] else "▶ replay",
                "bold magenta")
    else:
        mode = ("● live", "bold green")
    top = Text.assemble(("boomstate ", "bold"), mode, "  ")
    if snap and snap.replay is not None:
        top.append(replay_line(snap.replay) + f"  seq {snap.seq}  ", "bold magenta")
    elif snap:
        top.append(f"{snap.source}  t {snap.t_ns / 1e9:8.1f} s  seq {snap.seq}  ")
    if snap and not snap.health["healthy"]:
        top.append(f"unhealthy: {snap.health['reason']}  ", "bold red")
    top.append(message, "italic")
    return top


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
    """The replay's place and pace, after the header's mark: "12.3/40.0 s x1 (space . [ ] ← →)"
    (space pause/play, . step, [ ] speed, ← → seek)."""
    return f"{r['position_s']:.1f}/{r['length_s']:.1f} s x{r['speed']:g} (space . [ ] ← →)"
