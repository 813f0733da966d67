"""``boomstate bench --gpu``: the device check of the CUDA particle filter, in one run.

On a machine with an NVIDIA GPU and nvcc it builds the library (observers/cuda), makes a
first launch of a few steps (before the numba reference's compile, so that a device that cannot
run the filter says so within seconds), checks the GPU's estimates against the numba filter's
on the reference recording (same seed and streams: the trajectories must agree to 1e-6 of the
filter's own sigma, with the same flags and resamplings), and times: N = 1024, 16,384 and
1,048,576 per step and over the whole recording, fleets of 100 and 1,000 filters of 1024
particles (each its own crane: own seed and sensor set), the live per-sample call, and
`boomstate replay --speed max` of the recording with 1024 particles on the GPU and on the CPU
(the replay target: >= 50x real time). Sized to finish in a few minutes, the build included;
a row that would not (N = 1,048,576 on a slow GPU) times a stretch of the recording and says
so.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import time
from pathlib import Path

import numpy as np

from appliance.core.channels import parse_sensor_set
from appliance.core.errors import ObserverError
from appliance.recording.files import load
from observers.cuda import binding, kit
from observers.estimate import prepare, rmse
from observers.model.params import load_params
from observers.pf import ParticleFilter
from observers.tuning import load_pf_tuning

CUDA_DIR = Path(__file__).resolve().parents[2] / "observers" / "cuda"
#: the parity bound: the largest |x_gpu - x_cpu| / sigma_cpu over the run and the states.
#: The host build reaches 1e-12 and below; on a device FMA contraction, the shuffle-tree sums
#: and CUDA's maths library leave about 1e-13 a step. A looser bound (it was 0.05) let a
#: device-only race or an off-by-one resampling range pass: with the flags and the resample
#: counts it must also equal, a run that resampled differently once fails
PARITY_SIGMA = kit.PARITY_SIGMA  # the device kit's (observers/cuda/kit.py)
FLEET_STEPS = 2000
#: the first launch's steps, before the reference run (see _bench_gpu)
SMOKE_STEPS = 20
GRAPH_PARITY_STEPS = 4000
#: the seconds a single timed row may take; longer rows time a stretch
ROW_BUDGET_S = 45.0
SENSOR_SETS = kit.FLEET_SETS
#: the timed rows (particles, path), fleets (filters of 1024) and live calls (particles, calls)
ROWS = ((1024, "block"), (16_384, "block"), (16_384, "graph"), (1_048_576, "graph"))
FLEETS = (100, 1000)
LIVE = ((1024, 2000), (1_048_576, 200))
#: particles of the replay row, and its target (x real time)
REPLAY_PARTICLES = 1024
REPLAY_TARGET_X = 50.0


def build_library() -> float:
    """Build the CUDA library with nvcc (make -C observers/cuda device); the seconds taken."""
    t = time.perf_counter()
    r = subprocess.run(["make", "--no-print-directory", "-C", str(CUDA_DIR), "device"],
                       capture_output=True, text=True)
    if r.returncode != 0:
        raise ObserverError("building the CUDA library failed:\n"
                            + (r.stdout + r.stderr)[-3000:])
    return time.perf_counter() - t


def _gpu_filter(params, tuning, n: int, path: str = "auto") -> ParticleFilter:
    pf = ParticleFilter(params, tuning, particles=n, backend="cuda")
    pf.engine.set_path(path)
    return pf


def _timed_run(pf: ParticleFilter, arrays, steps: int):
    """(seconds, run) for the first ``steps`` steps from a fresh start."""
    u_hold, u_now, z, present, dt = (a[:steps] for a in arrays)
    pf.start(z[0], present[0], u_now[0])
    t = time.perf_counter()
    run = pf.run(u_hold, u_now, z, present, dt)
    return time.perf_counter() - t, run


def _row(params, tuning, arrays, n: int, path: str) -> dict:
    """One N on one path: a short probe, then the whole recording or the stretch that fits."""
    k = arrays[2].shape[0]
    pf = _gpu_filter(params, tuning, n, path)
    probe_steps = min(k, 200)
    _timed_run(pf, arrays, probe_steps)  # loads the module, captures the graph
    probe_s, _ = _timed_run(pf, arrays, probe_steps)
    steps = k if probe_s / probe_steps * k <= ROW_BUDGET_S else max(
        probe_steps, int(ROW_BUDGET_S / (probe_s / probe_steps)))
    seconds, _ = _timed_run(pf, arrays, steps)
    if steps == k:  # the whole recording: the median of three when it is quick
        reps = [seconds] + [_timed_run(pf, arrays, k)[0] for _ in range(2 if seconds < 5 else 0)]
        seconds = float(np.median(reps))
    us = seconds / steps * 1e6
    return {"particles": n, "path": pf.engine.path, "steps_timed": steps,
            "whole_recording": steps == k, "seconds": seconds, "us_per_step": us,
            "recording_s": us * k * 1e-6, "realtime_factor": 1e3 / us}


def _fleet(params, tuning, arrays_by_set, filters: int, n: int = 1024) -> dict:
    """``filters`` cranes in one launch, each with its own seed and sensor set."""
    probe = ParticleFilter(params, tuning, particles=16, backend="serial")
    steps = min(FLEET_STEPS, arrays_by_set[0][2].shape[0])
    pick = [arrays_by_set[f % len(arrays_by_set)] for f in range(filters)]
    stack = [np.ascontiguousarray(np.stack([a[i][:steps] for a in pick])) for i in range(5)]
    engine = binding.Engine(n, probe.p, probe.qsd, probe.rinv, probe.bounds, tuning.method,
                            tuning.resample_threshold, tuning.roughening,
                            [1000 + f for f in range(filters)])
    x0 = np.tile([0.3, 0.0, -1.7, 0.0], (filters, 1))
    sd0 = np.tile(np.asarray(tuning.p0_sigma, np.float64), (filters, 1))
    out = [np.empty((filters, steps, 4)), np.empty((filters, steps, 4, 4)),
           np.empty((filters, steps, 4)), np.empty((filters, steps)),
           np.empty((filters, steps)), np.empty((filters, steps, 8)),
           np.empty((filters, steps), np.uint8)]
    engine.reset(x0, sd0)
    # the warm-up runs as many steps as the timed run: the library sizes (and pins) its run
    # buffers for the longest run yet, ~750 MB for 1,000 cranes, which must not be timed
    engine.run(*stack, *out)
    engine.reset(x0, sd0)
    t = time.perf_counter()
    engine.run(*stack, *out)
    seconds = time.perf_counter() - t
    engine.close()
    us = seconds / steps * 1e6
    return {"filters": filters, "particles": n, "steps_timed": steps, "seconds": seconds,
            "us_per_step": us, "keeps_up_at_1khz": us <= 1000.0,
            "diverged": int(np.count_nonzero(out[6] & 2))}


def _live(params, tuning, arrays, n: int, calls: int) -> dict:
    """The per-sample call (pinned buffers, one stream): latency of each call."""
    u_hold, u_now, z, present, dt = arrays
    pf = _gpu_filter(params, tuning, n)
    pf.start(z[0], present[0], u_now[0])
    lat = np.empty(calls)
    for k in range(calls):
        t = time.perf_counter()
        pf.step(u_hold[k], z[k], present[k], dt[k])
        lat[k] = time.perf_counter() - t
    lat = lat[min(20, calls // 10):] * 1e6  # past the first calls
    return {"particles": n, "path": pf.engine.path, "calls": calls,
            "p50_us": float(np.median(lat)), "p99_us": float(np.percentile(lat, 99)),
            "max_us": float(lat.max())}


def _replay(recording: Path, sensors: str, backend: str) -> dict:
    """``boomstate replay REC --speed max --observer pf --particles N --backend B``: the
    whole live code path (decoding, ring, loop, its batches), the read excluded."""
    from appliance.replay.session import ReplayOptions, replay

    r = replay(recording, ReplayOptions(observer="pf", particles=REPLAY_PARTICLES,
                                        backend=backend, sensors=sensors))
    return {"backend": r["observer_settings"]["backend"], "particles": REPLAY_PARTICLES,
            "steps": r["steps"], "replay_s": r["calc_s"], "read_s": r["read_s"],
            "realtime_factor": r["realtime_factor"]}


class _Lines:
    """Each part of the check as one JSON line, written and flushed the moment it is done:
    a check cut short (a stage that hangs, a machine taken back) keeps what it found."""

    def __init__(self, path: Path | None):
        self.f = open(path, "a") if path else None  # held open for the whole check

    def __call__(self, part: str, result):
        if self.f:
            self.f.write(json.dumps({"part": part, "result": result}, default=str) + "\n")
            self.f.flush()
        return result

    def close(self) -> None:
        if self.f:
            self.f.close()


def bench_gpu(recording: Path, sensors: str = "gyro1,s2", build: bool = True,
              lines: Path | None = None) -> dict:
    """The device check; raises ObserverError where there is no GPU or no library.
    ``lines``: a file each part's result is appended to as a JSON line when it is done."""
    emit = _Lines(lines)
    try:
        return _bench_gpu(recording, sensors, build, emit)
    finally:
        emit.close()


def _bench_gpu(recording: Path, sensors: str, build: bool, emit: _Lines) -> dict:
    t_start = time.perf_counter()
    build_s = emit("build_s", build_library() if build else 0.0)
    if not binding.gpu_available():
        built = "built" if binding.library_path().exists() else "not built"
        raise ObserverError(f"bench --gpu: no NVIDIA GPU is usable here (the library "
                            f"{binding.library_path()}: {built}; GPUs seen: 0)")
    params, tuning = load_params(), load_pf_tuning().as_the_gpu_runs()
    rec = load(recording)
    arrays = prepare(rec.sensors, parse_sensor_set(sensors))
    k = arrays[2].shape[0]
    # the first kernel launch before anything else takes time (the numba reference's cold
    # compile takes minutes): a device that cannot run the filter says so within seconds
    smoke_s, smoke = _timed_run(_gpu_filter(params, tuning, 1024), arrays, SMOKE_STEPS)
    first = emit("smoke", {"steps": SMOKE_STEPS, "seconds": smoke_s,
                           "finite": bool(np.isfinite(smoke.x).all()
                                          and np.isfinite(smoke.sigma).all())})

    cpu = ParticleFilter(params, tuning, particles=1024, backend="cpu")
    cpu_s, cpu_run = _timed_run(cpu, arrays, k)
    gpu = _gpu_filter(params, tuning, 1024)
    _timed_run(gpu, arrays, 100)
    gpu_s, gpu_run = _timed_run(gpu, arrays, k)
    sigma = np.maximum(cpu_run.sigma, 1e-12)
    dev = np.abs(gpu_run.x - cpu_run.x)
    names = ("theta1", "omega1", "theta2", "omega2")
    parity = {
        "max_abs_diff": dict(zip(names, map(float, dev.max(axis=0)), strict=True)),
        "max_diff_over_sigma": dict(zip(names, map(float, (dev / sigma).max(axis=0)),
                                        strict=True)),
        "rmse_cpu": rmse(cpu_run, rec.truth) if rec.truth is not None else None,
        "rmse_gpu": rmse(gpu_run, rec.truth) if rec.truth is not None else None,
        "cpu_seconds": cpu_s, "gpu_seconds": gpu_s, "cpu_backend": cpu.backend,
        "resamples_cpu": cpu.resamples, "resamples_gpu": gpu.resamples,
    }
    # the large-N path too, on a stretch: N = 16,384 on both
    steps = min(k, GRAPH_PARITY_STEPS)
    _, cpu_big = _timed_run(ParticleFilter(params, tuning, particles=16_384, backend="cpu"),
                            arrays, steps)
    _, gpu_big = _timed_run(_gpu_filter(params, tuning, 16_384, "graph"), arrays, steps)
    big = np.abs(gpu_big.x - cpu_big.x) / np.maximum(cpu_big.sigma, 1e-12)
    parity["graph_path_max_diff_over_sigma"] = float(big.max())
    parity["graph_path_steps"] = steps
    parity["flags_equal"] = bool(np.array_equal(gpu_run.flags, cpu_run.flags)
                                 and np.array_equal(gpu_big.flags, cpu_big.flags))
    parity["resamples_equal"] = cpu.resamples == gpu.resamples
    parity["ok"] = (max(*parity["max_diff_over_sigma"].values(), float(big.max()))
                    <= PARITY_SIGMA and parity["flags_equal"] and parity["resamples_equal"])
    emit("parity", parity)

    rows = [emit("row", _row(params, tuning, arrays, n, path)) for n, path in ROWS]
    by_set = [prepare(rec.sensors[:FLEET_STEPS], parse_sensor_set(s)) for s in SENSOR_SETS]
    fleets = [emit("fleet", _fleet(params, tuning, by_set, b)) for b in FLEETS]
    live = [emit("live", _live(params, tuning, arrays, n, calls)) for n, calls in LIVE]
    replays = [emit("replay", _replay(recording, sensors, b)) for b in ("cuda", "cpu")]
    return {
        "device": binding.load().bs_pf_device_name().decode() or binding.load().bs_pf_backend()
        .decode(),
        "host": platform.processor() or platform.machine(), "cpu_cores": os.cpu_count(),
        "recording": str(recording), "sensors": sensors, "steps": k,
        "build_s": build_s, "smoke": first, "parity": parity, "rows": rows, "fleets": fleets,
        "live": live, "replays": replays,
        "targets": {
            "n1024_recording_le_0_25_s": rows[0]["recording_s"] <= 0.25,
            "n1m_step_le_1_ms": rows[-1]["us_per_step"] <= 1000.0,
            "fleet_1000_keeps_up": fleets[-1]["keeps_up_at_1khz"],
            "replay_pf_ge_50x": replays[0]["realtime_factor"] >= REPLAY_TARGET_X,
        },
        "total_s": time.perf_counter() - t_start,
    }


def format_gpu(r: dict) -> str:
    p = r["parity"]
    lines = [f"boomstate bench --gpu on {r['device']} (host {r['cpu_cores']} cores), "
             f"{r['recording']}, sensors {r['sensors']}, {r['steps']} steps; library built in "
             f"{r['build_s']:.1f} s",
             f"first launch: {r['smoke']['steps']} steps in {r['smoke']['seconds']:.3f} s, "
             f"estimates {'finite' if r['smoke']['finite'] else 'NOT FINITE'}",
             "",
             f"Parity with the numba filter (N = 1024, same seed, {p['cpu_backend']} CPU "
             f"backend): {'OK' if p['ok'] else 'FAILED'} (bound {PARITY_SIGMA} sigma)",
             "  state      max |gpu - cpu|   max / sigma   RMSE cpu   RMSE gpu"]
    for s in p["max_abs_diff"]:
        rc = p["rmse_cpu"][s] if p["rmse_cpu"] else float("nan")
        rg = p["rmse_gpu"][s] if p["rmse_gpu"] else float("nan")
        lines.append(f"  {s:<8} {p['max_abs_diff'][s]:17.3e} "
                     f"{p['max_diff_over_sigma'][s]:13.3e} {rc:10.4f} {rg:10.4f}")
    lines += [f"  whole recording: CPU {p['cpu_seconds']:.2f} s, GPU {p['gpu_seconds']:.3f} s; "
              f"resampled {p['resamples_cpu']} / {p['resamples_gpu']} times",
              f"  the graph path, N = 16,384 over {p['graph_path_steps']} steps: max "
              f"{p['graph_path_max_diff_over_sigma']:.3e} sigma",
              f"  flags step by step: {'the same' if p['flags_equal'] else 'DIFFERENT'}; "
              f"resample counts: {'the same' if p['resamples_equal'] else 'DIFFERENT'}",
              "",
              "  particles   path    steps timed   us/step   40 s recording   x real time"]
    for row in r["rows"]:
        note = "" if row["whole_recording"] else "  (a stretch; projected)"
        lines.append(f"  {row['particles']:>9,}   {row['path']:<6} {row['steps_timed']:>11}"
                     f" {row['us_per_step']:9.1f} {row['recording_s']:14.3f} s"
                     f" {row['realtime_factor']:12.1f}{note}")
    lines += ["", "  fleet     particles   steps   us/step (all cranes)   keeps up at 1 kHz"]
    for f in r["fleets"]:
        lines.append(f"  {f['filters']:>5}   {f['particles']:>9}   {f['steps_timed']:>5}"
                     f" {f['us_per_step']:22.1f}   {'yes' if f['keeps_up_at_1khz'] else 'NO'}")
    lines += ["", "  live per-sample call   path    p50 us   p99 us   max us"]
    for v in r["live"]:
        lines.append(f"  N = {v['particles']:<18,} {v['path']:<6} {v['p50_us']:8.1f}"
                     f" {v['p99_us']:8.1f} {v['max_us']:8.1f}")
    lines += ["", "  replay --speed max   backend   particles   steps   replay s   x real time"]
    for v in r["replays"]:
        lines.append(f"  {'':<20} {v['backend']:<9} {v['particles']:>9} {v['steps']:>7}"
                     f" {v['replay_s']:10.3f} {v['realtime_factor']:13.1f}")
    t = r["targets"]
    lines += ["", "Targets: N = 1024 over the recording <= 0.25 s: "
              f"{'met' if t['n1024_recording_le_0_25_s'] else 'NOT met'}; N = 1,048,576 a "
              f"step <= 1 ms: {'met' if t['n1m_step_le_1_ms'] else 'NOT met'}; 1,000 cranes "
              f"at 1 kHz: {'met' if t['fleet_1000_keeps_up'] else 'NOT met'}; replay with "
              f"{REPLAY_PARTICLES} particles >= {REPLAY_TARGET_X:.0f}x real time: "
              f"{'met' if t['replay_pf_ge_50x'] else 'NOT met'}",
              f"(the whole check: {r['total_s']:.0f} s)"]
    return "\n".join(lines)
