"""The demo's report on a simulated run: what the crane did and what the sensors alone tell."""

from __future__ import annotations

import numpy as np

from appliance.recording.json_mcap import Recording
from observers.model import layout as L
from observers.model.geometry import angle_readouts, tip_path
from observers.model.params import CraneParams


def _rms(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def demo_report(rec: Recording, params: CraneParams) -> str:
    """A table of the run: truth ranges, and the direct sensor readouts against the truth."""
    p = params.vector()
    s, tr = rec.sensors, rec.truth
    n = s.shape[0]
    ro = np.empty((n, 4))
    angle_readouts(s["s1"], s["s2"], p, ro)
    deg = np.degrees
    lines = ["What the crane did (truth)            min        max"]
    for name, col, conv, unit in (("main boom angle theta1", "theta1", deg, "deg"),
                                  ("jib angle theta2", "theta2", deg, "deg"),
                                  ("main boom rate omega1", "omega1", deg, "deg/s"),
                                  ("jib rate omega2", "omega2", deg, "deg/s")):
        v = conv(tr[col])
        lines.append(f"  {name:<28} {v.min():9.2f}  {v.max():9.2f}  {unit}")
    for c in ("p1a", "p1b", "p2a", "p2b"):
        v = tr[c] / 1e5
        lines.append(f"  chamber pressure {c:<11} {v.min():9.2f}  {v.max():9.2f}  bar")
    tip = np.empty((n, 2))
    tip_path(tr["theta1"], tr["theta2"], p, tip)
    lines.append(f"  tip x / y                    {tip[:, 0].min():9.3f}  {tip[:, 0].max():9.3f}"
                 f"  m / {tip[:, 1].min():.3f} .. {tip[:, 1].max():.3f} m")
    force1 = s["p1a"] * p[L.AREA_A] - s["p1b"] * p[L.AREA_B]
    force2 = s["p2a"] * p[L.AREA_A] - s["p2b"] * p[L.AREA_B]
    lines.append(f"  cylinder force (measured p)  {np.nanmin(force1) / 1e3:9.2f}  "
                 f"{np.nanmax(force1) / 1e3:9.2f}  kN lift; {np.nanmin(force2) / 1e3:.2f} .. "
                 f"{np.nanmax(force2) / 1e3:.2f} kN tilt")
    lines += ["",
              "Direct sensor readouts against the truth      RMSE",
              f"  theta1 from s1 (lift cylinder inverse)   {_rms(ro[:, 0] - tr['theta1']):.2e} rad",
              f"  theta2 from s2 (four-bar inverse)        {_rms(ro[:, 1] - tr['theta2']):.2e} rad",
              f"  omega1 from gyro1                        {_rms(s['gyro1'] - tr['omega1']):.2e}"
              " rad/s",
              f"  omega2 from gyro2 - gyro1                "
              f"{_rms(s['gyro2'] - s['gyro1'] - tr['omega2']):.2e} rad/s"]
    return "\n".join(lines)
