"""``boomstate estimate``: run an observer over a recording and report the paper's timing split."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from appliance.errors import ConfigError, RecordingError
from appliance.estimates import ESTIMATE_SCHEMA, ESTIMATE_TOPIC, estimate_table, write_run_csv
from appliance.files import load
from appliance.recording import Recording, write_recording
from appliance.types import STATE_NAMES, STATE_UNITS
from observers.estimate import estimate, rmse
from observers.params import load_params
from observers.pf import ParticleFilter
from observers.tuning import load_pf_tuning, load_tuning
from observers.ukf import Ukf, format_sensor_set, parse_sensor_set

#: the paper's UKF RMSE with the gyro1,s2 sensor set (theta1, theta2, omega2)
PAPER_UKF_RMSE = {"theta1": 0.2174, "theta2": 0.0203, "omega2": 0.1401}
#: the paper's particle filter RMSE with the same sensor set
PAPER_PF_RMSE = {"theta1": 0.2684, "theta2": 0.0212, "omega2": 0.1448}


def make_observer(observer: str, params_path: Path | None = None,
                  tuning_path: Path | None = None, particles: int | None = None,
                  seed: int | None = None, backend: str | None = None):
    """The UKF or the particle filter, from the parameter and tuning files."""
    params = load_params(params_path)
    if observer == "ukf":
        if particles is not None or seed is not None or backend is not None:
            raise ConfigError("--particles, --seed and --backend are particle filter options "
                              "(use --observer pf)")
        return Ukf(params, load_tuning(tuning_path))
    if observer == "pf":
        return ParticleFilter(params, load_pf_tuning(tuning_path), particles, seed, backend)
    raise ConfigError(f"unknown observer {observer!r}: ukf or pf")


def observer_settings(obs) -> dict:
    """What a report, a recording, an event and a snapshot say about the observer."""
    if isinstance(obs, ParticleFilter):
        return {"observer": "pf", "particles": obs.n, "seed": obs.seed, "backend": obs.backend,
                "threads": obs.threads, "resampling": obs.tuning.resampling,
                **({"device": obs.device} if obs.backend == "cuda" else {})}
    return {"observer": "ukf", "backend": "cpu"}


def run_estimate(input_path: Path, sensors: str, out: Path | None,
                 params_path: Path | None = None, tuning_path: Path | None = None,
                 observer: str = "ukf", particles: int | None = None, seed: int | None = None,
                 backend: str | None = None) -> dict:
    """Estimate over a recording; returns the report (times in s, RMSE per state)."""
    mask = parse_sensor_set(sensors)
    if out is not None and out.suffix.lower() not in (".csv", ".mcap"):
        raise RecordingError(f"{out}: unknown output type '{out.suffix}' (use .csv or .mcap)")
    obs = make_observer(observer, params_path, tuning_path, particles, seed, backend)
    t0 = time.perf_counter()
    warm_up(obs)
    warm_up_files()
    t1 = time.perf_counter()
    rec = load(input_path)
    t2 = time.perf_counter()
    run = estimate(obs, rec.sensors, mask)
    t3 = time.perf_counter()
    if out is not None:
        if out.suffix.lower() == ".csv":
            write_run_csv(out, rec.sensors["t_ns"], run)
        else:
            table = estimate_table(rec.sensors["t_ns"], run)
            tuning = {k: repr(v) for k, v in obs.tuning.__dict__.items()}
            meta = {**rec.metadata, "estimate": {
                **tuning, **observer_settings(obs), "sensors": format_sensor_set(mask),
                "source": str(input_path)}}
            write_recording(out, Recording(rec.sensors, rec.truth, meta),
                            extra=[(ESTIMATE_TOPIC, ESTIMATE_SCHEMA, table)])
    t4 = time.perf_counter()
    n = int(rec.sensors.shape[0])
    duration = float(rec.sensors["t_ns"][-1] - rec.sensors["t_ns"][0]) * 1e-9
    calc = t3 - t2
    report = {
        **observer_settings(obs), "sensors": format_sensor_set(mask), "steps": n,
        "read_s": t2 - t1, "calc_s": calc, "write_s": t4 - t3, "total_s": t4 - t1,
        "startup_s": t1 - t0,
        "steps_per_s": n / calc if calc > 0 else float("inf"),
        "realtime_factor": duration / calc if calc > 0 else float("inf"),
        "rmse": rmse(run, rec.truth) if rec.truth is not None else None,
        "rmse_vs_measured": rmse_vs_measured(run, rec.sensors, obs.p, mask),
        "divergences": obs.divergences, "truncated_input": rec.truncated,
    }
    if isinstance(obs, ParticleFilter):
        report.update(resamples=obs.resamples, recoveries=obs.recoveries,
                      ess_median=float(np.median(run.ess)))
    else:
        report["cholesky_repairs"] = obs.repairs
    return report


def rmse_vs_measured(run, sensors: np.ndarray, p: np.ndarray, mask: np.ndarray) -> dict:
    """RMSE of each state against what the recorded sensors say (angles from the cylinder
    lengths, rates from the gyros), for the states whose sensors the filter did not use: how
    good the virtual sensor was, on data without a /truth. NaN where never measured."""
    from observers.kernels.geometry import angle_readouts

    s1, s2, g1, g2 = (np.ascontiguousarray(sensors[c], dtype=np.float64)
                      for c in ("s1", "s2", "gyro1", "gyro2"))
    angles = np.empty((len(s1), 4))
    angle_readouts(s1, s2, p, angles)
    meas = {"theta1": angles[:, 0], "omega1": g1, "theta2": angles[:, 1], "omega2": g2 - g1}
    used = {"theta1": mask[0], "omega1": mask[2], "theta2": mask[1],
            "omega2": mask[2] and mask[3]}
    out = {}
    for i, st in enumerate(STATE_NAMES):
        if used[st]:
            continue
        err = run.x[:, i] - meas[st]
        ok = np.isfinite(err)
        out[st] = float(np.sqrt(np.mean(err[ok] ** 2))) if ok.any() else float("nan")
    return out


def warm_up(obs) -> None:
    """Load (or compile) every kernel the whole-run and the per-sample call use, on a small
    copy of the filter, so that neither a timing nor the first live sample pays for it."""
    from appliance.types import SENSOR_DTYPE
    from observers.estimate import prepare

    s = np.zeros(3, dtype=SENSOR_DTYPE)
    s["t_ns"] = [0, 1_000_000, 2_000_000]
    for c in ("s1", "s2", "gyro1", "gyro2"):
        s[c] = np.nan
    s["s1"], s["s2"] = 1.0, 1.5
    for c in ("p1a", "p1b", "p2a", "p2b"):
        s[c] = 4e6
    if isinstance(obs, ParticleFilter):
        probe = ParticleFilter(obs.params, obs.tuning, particles=16, backend=obs.backend)
    else:
        probe = Ukf(obs.params, obs.tuning)
    u_hold, u_now, z, present, dt = prepare(s, np.ones(4, dtype=np.bool_))
    probe.start(z[0], present[0], u_now[0])
    probe.run(u_hold, u_now, z, present, dt)
    probe.step(u_hold[1], z[1], present[1], dt[1])


def warm_up_files() -> None:
    """Load the recording reader's and the CSV writer's kernels (see warm_up)."""
    from appliance import csv_splice, json_rows, mcap_scan

    for module in (mcap_scan, json_rows, csv_splice):
        module.warm()


def observer_name(r: dict) -> str:
    """'ukf', or 'pf (1024 particles, seed 0, systematic resampling, parallel on 2 threads)'
    from observer_settings."""
    if r["observer"] != "pf":
        return r["observer"]
    where = (f"on {r.get('device') or 'the GPU'}" if r["backend"] == "cuda" else
             f"on {r['threads']} thread{'s' if r['threads'] > 1 else ''}")
    return (f"pf ({r['particles']} particles, seed {r['seed']}, {r['resampling']} "
            f"resampling, {r['backend']} {where})")


def format_report(name: str, r: dict) -> str:
    who = observer_name(r)
    lines = [f"boomstate estimate: {who} on {name}, sensors {r['sensors']}, "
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
    if r["observer"] == "pf":
        lines.append(f"  resampled on {r['resamples']} steps, median ESS "
                     f"{r['ess_median']:.0f}, weight collapses recovered {r['recoveries']}, "
                     f"divergences {r['divergences']}")
    elif r["cholesky_repairs"] or r["divergences"]:
        lines.append(f"  Cholesky repairs {r['cholesky_repairs']}, divergences "
                     f"{r['divergences']}")
    if r.get("rmse_vs_measured"):
        lines += ["", "RMSE against the recorded sensors the filter did not use"]
        for st, v in r["rmse_vs_measured"].items():
            lines.append(f"  {st:<8} {STATE_UNITS[st]:<8}         {v:10.4f}")
    if r["rmse"]:
        paper_rmse = PAPER_PF_RMSE if r["observer"] == "pf" else PAPER_UKF_RMSE
        lines += ["", f"RMSE against /truth            this run   paper {r['observer'].upper()} "
                      "(gyro1,s2)"]
        for s in STATE_NAMES:
            paper = paper_rmse.get(s)
            lines.append(f"  {s:<8} {STATE_UNITS[s]:<8}         {r['rmse'][s]:10.4f}   "
                         + (f"{paper:.4f}" if paper else "-"))
    return "\n".join(lines)
