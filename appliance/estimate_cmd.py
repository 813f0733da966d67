"""``boomstate estimate``: run an observer over a recording and report the paper's timing split."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from appliance.errors import RecordingError
from appliance.estimates import ESTIMATE_SCHEMA, ESTIMATE_TOPIC, estimate_table, write_table_csv
from appliance.files import load
from appliance.recording import Recording, write_recording
from appliance.types import STATE_NAMES, STATE_UNITS
from observers.estimate import estimate, rmse
from observers.params import load_params
from observers.tuning import load_tuning
from observers.ukf import Ukf, format_sensor_set, parse_sensor_set

#: the paper's UKF RMSE with the gyro1,s2 sensor set (theta1, theta2, omega2)
PAPER_UKF_RMSE = {"theta1": 0.2174, "theta2": 0.0203, "omega2": 0.1401}


def run_estimate(input_path: Path, sensors: str, out: Path | None,
                 params_path: Path | None = None, tuning_path: Path | None = None) -> dict:
    """Estimate over a recording; returns the report (times in s, RMSE per state)."""
    mask = parse_sensor_set(sensors)
    if out is not None and out.suffix.lower() not in (".csv", ".mcap"):
        raise RecordingError(f"{out}: unknown output type '{out.suffix}' (use .csv or .mcap)")
    ukf = Ukf(load_params(params_path), load_tuning(tuning_path))
    t0 = time.perf_counter()
    _warm_up(ukf)
    t1 = time.perf_counter()
    rec = load(input_path)
    t2 = time.perf_counter()
    run = estimate(ukf, rec.sensors, mask)
    t3 = time.perf_counter()
    if out is not None:
        table = estimate_table(rec.sensors["t_ns"], run)
        if out.suffix.lower() == ".csv":
            write_table_csv(out, table)
        else:
            meta = {**rec.metadata, "estimate": {
                "observer": "ukf", "sensors": format_sensor_set(mask),
                "source": str(input_path), **{k: repr(v) for k, v in
                                              ukf.tuning.__dict__.items()}}}
            write_recording(out, Recording(rec.sensors, rec.truth, meta),
                            extra=[(ESTIMATE_TOPIC, ESTIMATE_SCHEMA, table)])
    t4 = time.perf_counter()
    n = int(rec.sensors.shape[0])
    duration = float(rec.sensors["t_ns"][-1] - rec.sensors["t_ns"][0]) * 1e-9
    calc = t3 - t2
    report = {
        "observer": "ukf", "sensors": format_sensor_set(mask), "steps": n,
        "read_s": t2 - t1, "calc_s": calc, "write_s": t4 - t3, "total_s": t4 - t1,
        "startup_s": t1 - t0,
        "steps_per_s": n / calc if calc > 0 else float("inf"),
        "realtime_factor": duration / calc if calc > 0 else float("inf"),
        "rmse": rmse(run, rec.truth) if rec.truth is not None else None,
        "cholesky_repairs": ukf.repairs, "divergences": ukf.divergences,
        "truncated_input": rec.truncated,
    }
    return report


def _warm_up(ukf: Ukf) -> None:
    """Load the compiled kernels (numba cache) before timing; uses a copy of the filter."""
    from appliance.types import SENSOR_DTYPE
    from observers.estimate import prepare

    s = np.zeros(3, dtype=SENSOR_DTYPE)
    s["t_ns"] = [0, 1_000_000, 2_000_000]
    for c in ("s1", "s2", "gyro1", "gyro2"):
        s[c] = np.nan
    s["s1"], s["s2"] = 1.0, 1.5
    for c in ("p1a", "p1b", "p2a", "p2b"):
        s[c] = 4e6
    probe = Ukf(ukf.params, ukf.tuning)
    u_hold, u_now, z, present, dt = prepare(s, np.ones(4, dtype=np.bool_))
    probe.start(z[0], present[0], u_now[0])
    probe.run(u_hold, u_now, z, present, dt)
    probe.step(u_hold[1], z[1], present[1], dt[1])


def format_report(name: str, r: dict) -> str:
    lines = [f"boomstate estimate: {r['observer']} on {name}, sensors {r['sensors']}, "
             f"{r['steps']} steps" + ("  (input truncated)" if r["truncated_input"] else ""),
             "                               seconds",
             f"  reading from file          {r['read_s']:8.3f}",
             f"  calculations               {r['calc_s']:8.3f}   "
             f"({r['calc_s'] / r['steps'] * 1e6:.2f} us per step)",
             f"  writing to file            {r['write_s']:8.3f}",
             f"  total                      {r['total_s']:8.3f}",
             f"  steps per second     {r['steps_per_s']:14,.0f}   real-time factor "
             f"{r['realtime_factor']:,.0f}x",
             f"  (kernel start-up, not in the total: {r['startup_s']:.3f} s)"]
    if r["cholesky_repairs"] or r["divergences"]:
        lines.append(f"  Cholesky repairs {r['cholesky_repairs']}, divergences "
                     f"{r['divergences']}")
    if r["rmse"]:
        lines += ["", "RMSE against /truth            this run   paper UKF (gyro1,s2)"]
        for s in STATE_NAMES:
            paper = PAPER_UKF_RMSE.get(s)
            lines.append(f"  {s:<8} {STATE_UNITS[s]:<8}         {r['rmse'][s]:10.4f}   "
                         + (f"{paper:.4f}" if paper else "-"))
    return "\n".join(lines)
