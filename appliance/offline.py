"""Offline estimation: a recording file in, whole-run observer calls, an estimate file out
(``boomstate estimate``, and the benchmark that times it), with the timing split of the paper:
reading, calculations, writing (a CSV is written beside the calculations: what is left after
them is the writing's share)."""

from __future__ import annotations

import os
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from appliance.core.channels import STATE_NAMES, format_sensor_set, parse_sensor_set
from appliance.core.errors import RecordingError
from appliance.core.progress import Progress
from appliance.recording.estimates import (
    ESTIMATE_SCHEMA,
    ESTIMATE_TOPIC,
    RunCsvWriter,
    estimate_table,
)
from appliance.recording.files import load
from appliance.recording.files import warm_up as warm_up_files
from appliance.recording.json_mcap import Recording, write_recording
from observers.augment import NAMES as AUG_NAMES
from observers.augment import WHY as AUG_WHY
from observers.estimate import concat_runs, estimate, estimate_parts, rmse
from observers.factory import make_observer, warm_up
from observers.protocol import FLAG_MISMATCH, Run


def run_estimate(input_path: Path, sensors: str, out: Path | None,
                 params_path: Path | None = None, tuning_path: Path | None = None,
                 observer: str = "ukf", particles: int | None = None, seed: int | None = None,
                 backend: str | None = None, progress: bool = False,
                 rec: Recording | None = None) -> dict:
    """Estimate over a recording; returns the report (times in s, RMSE per state).
    progress: a bar on stderr where it is a terminal; rec: the recording at input_path,
    already read (the fleet's task reads it once for its summary too)."""
    mask = parse_sensor_set(sensors)
    if out is not None and out.suffix.lower() not in (".csv", ".mcap"):
        raise RecordingError(f"{out}: unknown output type '{out.suffix}' (use .csv or .mcap)")
    obs = make_observer(observer, params_path, tuning_path, particles, seed, backend)
    t0 = time.perf_counter()
    warm_up(obs)
    warm_up_files()
    t1 = time.perf_counter()
    rec = load(input_path) if rec is None else rec
    t2 = time.perf_counter()
    csv = out is not None and out.suffix.lower() == ".csv"
    with Progress("estimate", rec.sensors.shape[0], "steps",
                  enabled=None if progress else False) as bar:
        if csv:
            parts, t3 = estimate_writing_csv(obs, rec.sensors, mask, out, bar)
        else:
            run = estimate(obs, rec.sensors, mask, bar.update if bar.enabled else None)
            t3 = time.perf_counter()
    if out is not None:
        if not csv:
            table = estimate_table(rec.sensors["t_ns"], run)
            tuning = {k: repr(v) for k, v in obs.tuning.__dict__.items()}
            meta = {**rec.metadata, "estimate": {
                **tuning, **obs.describe(), "sensors": format_sensor_set(mask),
                "source": str(input_path)}, "observer_crane": obs.params.as_metadata()}
            write_recording(out, Recording(rec.sensors, rec.truth, meta),
                            extra=[(ESTIMATE_TOPIC, ESTIMATE_SCHEMA, table)])
    t4 = time.perf_counter()
    if csv:
        run = concat_runs(parts)  # for the report: the file is written, the total taken
    n = int(rec.sensors.shape[0])
    duration = float(rec.sensors["t_ns"][-1] - rec.sensors["t_ns"][0]) * 1e-9
    calc = t3 - t2
    report = {
        **obs.describe(), "sensors": format_sensor_set(mask), "steps": n,
        "read_s": t2 - t1, "calc_s": calc, "write_s": t4 - t3, "total_s": t4 - t1,
        "startup_s": t1 - t0, "overlapped": csv,
        "steps_per_s": n / calc if calc > 0 else float("inf"),
        "realtime_factor": duration / calc if calc > 0 else float("inf"),
        "rmse": rmse(run, rec.truth) if rec.truth is not None else None,
        "rmse_vs_measured": rmse_vs_measured(run, rec.sensors, obs.p, mask),
        "divergences": obs.divergences, "truncated_input": rec.truncated,
        "tare_kg": obs.params.tare_kg,
    }
    report.update({k: v for k, v in obs.counters().items() if k not in ("divergences", "ess")})
    report["augmented"] = augmented_report(run)
    report["mismatch_share"] = float(np.mean(run.flags & FLAG_MISMATCH > 0))
    if run.ess is not None:
        report["ess_median"] = float(np.median(run.ess))
    return report


#: steps per part where the CSV is written while the next part is estimated: the writing
#: left after the last part is a part's (a few ms), and the parts' calls cost nothing beside
OVERLAP_STEPS = 2_500
#: whether the CSV is written on a second thread beside the estimate (set_write_beside)
_write_beside = True


def set_write_beside(on: bool) -> None:
    """Write an estimate's CSV beside the calculation (the default: on two cores the writing
    hides behind it), or after it on one thread (off: for a process that runs one estimate
    per core beside others, such as a fleet's worker, where a second thread only competes)."""
    global _write_beside
    _write_beside = bool(on)


def estimate_writing_csv(obs, sensors: np.ndarray, mask: np.ndarray, out: Path,
                         bar: Progress) -> tuple[list[Run], float]:
    """The estimate of the recording, its CSV written part by part on a second thread while
    the next part is estimated (the observers' kernels run without the GIL, so on two cores
    the writing hides behind the calculation): the same run and the same file as estimate
    then write_run_csv. Returns the run's parts (observers.estimate.concat_runs joins them)
    and when its calculation ended (perf_counter)."""
    t_ns, parts, pending, k = sensors["t_ns"], [], [], 0
    part_path = out.with_name(f".{out.name}.part")  # out appears whole, or not at all
    try:
        with RunCsvWriter(part_path, out) as writer, ThreadPoolExecutor(1, "estimate-csv") as pool:
            steps = OVERLAP_STEPS if _write_beside else max(1, sensors.shape[0])
            for part in estimate_parts(obs, sensors, mask, steps):
                n = part.x.shape[0]
                pending.append(pool.submit(writer.write, t_ns[k:k + n], part))
                parts.append(part)
                k += n
                bar.update(k)
                while pending and pending[0].done():  # a failed write stops the run here
                    pending.pop(0).result()
            t_calc = time.perf_counter()
            for f in pending:
                f.result()
        os.replace(part_path, out)
    except BaseException:
        part_path.unlink(missing_ok=True)
        raise
    return parts, t_calc


def augmented_report(run) -> dict:
    """Each augmented unknown the observer estimated: why (observers.augment), its final
    estimate and sigma, in SI units."""
    out = {}
    for name in AUG_NAMES:
        got = run.unknown(name)
        if got is not None:
            out[name] = {"why": AUG_WHY[name], "final": float(got[0][-1]),
                         "sigma": float(got[1][-1])}
    return out


def rmse_vs_measured(run, sensors: np.ndarray, p: np.ndarray, mask: np.ndarray) -> dict:
    """RMSE of each state against what the recorded sensors say (angles from the cylinder
    lengths, rates from the gyros), for the states whose sensors the filter did not use: how
    good the virtual sensor was, on data without a /truth. NaN where never measured."""
    from observers.model.geometry import angle_readouts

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
