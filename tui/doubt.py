"""What the filter doubts, as pure functions of a snapshot and the history: the NIS against its
chi-square band as a sparkline, the model-mismatch flag, the payload with its sigma, and each
sensor's health (used or not, rate, stale, last value)."""

from __future__ import annotations

import functools
import math

from rich.text import Text

from appliance.core.chi2 import chi2_ppf
from appliance.core.messages import Snapshot
from tui.history import History

#: the NIS sparkline's span (s) and its levels, on a log scale from BAND_LO / 10 to BAND_HI x 10
NIS_SPAN_S = 10.0
LEVELS = "▁▂▃▄▅▆▇█"
MEASURED = ("s1", "s2", "gyro1", "gyro2")
PRESSURES = ("p1a", "p1b", "p2a", "p2b")
#: a channel whose rate is below this share of the input's is shown as dropping samples
RATE_OK = 0.98


@functools.lru_cache(maxsize=8)
def nis_band(m: int) -> tuple[float, float]:
    """The two-sided 95% band of a consistent filter's NIS over m channels."""
    return chi2_ppf(0.025, m), chi2_ppf(0.975, m)


def _level(v: float, lo: float, hi: float) -> int:
    a, b = math.log(lo / 10), math.log(hi * 10)
    x = (math.log(max(v, 1e-12)) - a) / (b - a)
    return min(len(LEVELS) - 1, max(0, int(x * len(LEVELS))))


def nis_sparkline(hist: History, width: int) -> Text:
    """The last NIS_SPAN_S seconds of NIS, one cell per stretch of snapshots (its largest):
    green inside
    the 95% band of its channel count, red above (the model does not explain the data),
    yellow below (the filter more cautious than it needs)."""
    vals = [(v, m) for v, m in hist.nis(NIS_SPAN_S) if m > 0 and math.isfinite(v)]
    out = Text()
    if not vals or width <= 0:
        return out.append("·" * max(width, 0), "dim")
    n = len(vals)
    cells = min(width, n)
    for c in range(cells):  # each cell the largest NIS of its stretch: a burst stays seen
        chunk = vals[c * n // cells:(c + 1) * n // cells]
        v, m = max(chunk)
        lo, hi = nis_band(m)
        style = "red" if v > hi else ("yellow" if v < lo else "green")
        out.append(LEVELS[_level(v, lo, hi)], style)
    return out


def nis_summary(hist: History) -> Text:
    """The mean NIS per channel over the sparkline's span (about 1 for an honest filter) and
    the share of its snapshots inside the band."""
    vals = [(v, m) for v, m in hist.nis(NIS_SPAN_S) if m > 0 and math.isfinite(v)]
    if not vals:
        return Text("no measurement", "dim")
    inside = sum(1 for v, m in vals if nis_band(m)[0] <= v <= nis_band(m)[1]) / len(vals)
    per_ch = sum(v / m for v, m in vals) / len(vals)
    style = "green" if inside >= 0.85 else ("yellow" if inside >= 0.6 else "red")
    return Text.assemble(f"{per_ch:.1f}/ch ", (f"{inside:.0%} in band", style))


def payload_line(snap: Snapshot) -> Text:
    p = (snap.unknowns or {}).get("payload_kg")
    if not p or p[0] is None or not math.isfinite(p[0]):
        return Text.assemble("payload ", ("— not observable here", "dim"))
    kg, sg = p
    sg_s = f"{sg:.0f}" if sg is not None and math.isfinite(sg) else "?"
    return Text.assemble("payload ", (f"{kg:.0f} ± {sg_s} kg", "bold"))


def mismatch_line(snap: Snapshot, hist: History) -> Text:
    """The monitor's verdict beside the NIS summary."""
    if snap.mismatch:
        return Text.assemble((" MISMATCH ", "bold reverse red"), " ", nis_summary(hist))
    return Text.assemble(nis_summary(hist), (" model ok", "green"))


def sensor_rows(snap: Snapshot, hist: History) -> list[Text]:
    """One line per measured channel (■ used by the filter, □ not), its rate, its state
    (ok, stale, dropping samples, never seen) and last value; then the pressures in one."""
    rate_in = snap.rates.get("input_rate_hz") or math.nan
    stale = set(snap.stale)
    rows = []
    for c in MEASURED:
        used = bool(snap.sensors.get(c))
        hz = hist.rate_hz(c)
        if c in stale:
            state, style = "STALE", "bold red"
        elif snap.seen.get(c) == 0:
            state, style = "none", "red"
        elif math.isfinite(hz) and math.isfinite(rate_in) and rate_in > 0 \
                and hz < RATE_OK * rate_in:
            state, style = f"{1 - hz / rate_in:.0%} lost", "yellow"
        else:
            state, style = "ok", "green"
        v = snap.measured.get(c)
        last = f"{v:+.4f}" if v is not None and math.isfinite(v) else "—"
        hz_s = f"{hz:4.0f}Hz" if math.isfinite(hz) else "   —  "
        rows.append(Text.assemble(f"{c:<5}", ("■" if used else "□", "bold" if used else "dim"),
                                  f" {hz_s} ", (f"{state:<8}", style), f"{last:>8}"))
    bad = [c for c in PRESSURES if c in stale]
    rows.append(Text.assemble("p1a..p2b ", (f"stale {','.join(bad)}", "bold red") if bad
                              else ("ok", "green")))
    return rows


def doubt_panel(snap: Snapshot, hist: History, width: int) -> Text:
    """The whole panel, for a box width cells wide."""
    out = Text.assemble(("NIS ", "bold"), nis_sparkline(hist, max(width - 4, 1)), "\n")
    out.append_text(mismatch_line(snap, hist))
    out.append("\n")
    out.append_text(payload_line(snap))
    for r in sensor_rows(snap, hist):
        out.append("\n")
        out.append_text(r)
    return out
