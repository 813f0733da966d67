"""What a recording holds: counts, duration, rate, gaps, dropouts (for ``boomstate info``)."""

from __future__ import annotations

import numpy as np

from appliance.core.channels import CHANNELS
from appliance.recording.json_mcap import Recording


def summarise(rec: Recording) -> dict:
    """Facts about a recording as a JSON-ready dict."""
    s = rec.sensors
    t = s["t_ns"]
    n = int(s.shape[0])
    dt = np.diff(t)
    period_ns = float(np.median(dt)) if n > 1 else float("nan")
    # a gap: a step of more than 1.5 nominal periods, or a jump in the sequence number
    gap_idx = np.flatnonzero((dt > 1.5 * period_ns) | (np.diff(s["seq"]) != 1)) if n > 1 else []
    gaps = [{"after_seq": int(s["seq"][i]), "at_s": float((t[i] - t[0]) * 1e-9),
             "missing_samples": max(int(s["seq"][i + 1] - s["seq"][i]) - 1,
                                    int(round(dt[i] / period_ns)) - 1)} for i in gap_idx]
    out = {
        "samples": n,
        "duration_s": float((t[-1] - t[0]) * 1e-9) if n else 0.0,
        "rate_hz": 1e9 / period_ns if n > 1 else float("nan"),
        "gaps": gaps,
        "absent": {c: int(np.isnan(s[c]).sum()) for c in CHANNELS},
        "topics": rec.topics or {"/sensors": n, **({"/truth": int(rec.truth.shape[0])}
                                                   if rec.truth is not None else {})},
        "metadata": rec.metadata,
        "truncated": rec.truncated,
    }
    return out


def format_summary(name: str, info: dict) -> str:
    """The human-readable form of :func:`summarise`."""
    lines = [f"{name}" + ("  (TRUNCATED: cut off while being written; read up to its last "
                          "complete chunk)" if info["truncated"] else ""),
             f"  samples   {info['samples']}",
             f"  duration  {info['duration_s']:.3f} s",
             f"  rate      {info['rate_hz']:.1f} Hz",
             "  channels  " + ", ".join(f"{k} ({v} messages)" for k, v in info["topics"].items())]
    if info["gaps"]:
        lines.append(f"  gaps      {len(info['gaps'])}:")
        for g in info["gaps"][:10]:
            lines.append(f"            after seq {g['after_seq']} at {g['at_s']:.3f} s, "
                         f"{g['missing_samples']} sample(s) missing")
        if len(info["gaps"]) > 10:
            lines.append(f"            ... and {len(info['gaps']) - 10} more")
    else:
        lines.append("  gaps      none")
    absent = {k: v for k, v in info["absent"].items() if v}
    lines.append("  absent    " + (", ".join(f"{k} {v}" for k, v in absent.items())
                                   if absent else "none"))
    for name_, rec in sorted(info["metadata"].items()):
        if name_ == "crane_params":
            lines.append(f"  metadata  {name_}: {len(rec)} values")
        else:
            lines.append(f"  metadata  {name_}: " + ", ".join(f"{k}={v}" for k, v in rec.items()))
    return "\n".join(lines)
