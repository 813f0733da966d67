"""``boomstate bench``: our UKF against filterpy's on the same model, noise and data.

Medians over repeats (min and max beside them): the machine is shared and timings wander.
filterpy runs on a prefix of the recording (it is slow); its cost per step does not depend on
which steps, as every step does the same work.
"""

from __future__ import annotations

import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from appliance.bench.pf import bench_pf, format_pf
from appliance.bench.stats import stats, time_live
from appliance.core.channels import parse_sensor_set
from appliance.offline import run_estimate
from appliance.recording.files import load, open_recording
from appliance.recording.reference import reference_recording
from observers.estimate import prepare
from observers.model.dynamics import measure, step_scalar
from observers.model.params import load_params
from observers.tuning import load_tuning
from observers.ukf import Ukf


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _time_calls(ukf: Ukf, arrays: tuple, repeats: int) -> tuple[list[float], list[float]]:
    """Seconds of the whole-run call (``repeats`` times) and of the per-sample call over a
    recording's arrays (u_hold, u_now, z, present, dt), kernels loaded first."""
    u_hold, u_now, z, present, dt = arrays
    ukf.start(z[0], present[0], u_now[0])
    ukf.run(u_hold[:10], u_now[:10], z[:10], present[:10], dt[:10])  # load the kernels
    ukf.step(u_hold[1], z[1], present[1], dt[1])
    whole = []
    for _ in range(repeats):
        ukf.start(z[0], present[0], u_now[0])
        t = time.perf_counter()
        ukf.run(u_hold, u_now, z, present, dt)
        whole.append(time.perf_counter() - t)
    return whole, time_live(ukf, arrays, z.shape[0], max(3, repeats // 2))


def _time_augmented(params, tuning, sensors: np.ndarray, sensor_set: str, repeats: int
                    ) -> dict:
    """The augmented UKF (what the set observes: observers.augment) on a recording's
    samples: whole-run and per-sample call, us per step, and its state's size."""
    mask = parse_sensor_set(sensor_set)
    arrays = prepare(sensors, mask)
    ukf = Ukf(params, tuning)
    ukf.use_sensors(mask)
    whole, live = _time_calls(ukf, arrays, repeats)
    n = arrays[2].shape[0]
    return {"states": 4 + len(ukf.names), "augmented": list(ukf.names),
            "whole": stats(whole, n), "live": stats(live, n)}


def bench_ukf(recording: Path | None = None, sensors: str = "gyro1,s2", repeats: int = 7,
              filterpy_steps: int = 2000, pf: bool = True) -> dict:
    """Time the whole-run call, the per-sample call and, where it is installed, filterpy
    (and the particle filter) on ``recording`` (default: the reference cycle); returns the
    report."""
    recording = recording or reference_recording()
    rec = load(recording)
    params, tuning = load_params(), load_tuning()
    mask = parse_sensor_set(sensors)
    u_hold, u_now, z, present, dt = arrays = prepare(rec.sensors, mask)
    n = z.shape[0]
    ukf = Ukf(params, tuning)  # the crane's 4 states, as filterpy runs them
    whole, live = _time_calls(ukf, arrays, repeats)
    augmented = {s: _time_augmented(params, tuning, rec.sensors, s, repeats)
                 for s in (sensors, "all")}
    m = min(filterpy_steps, n)
    fp_times = _time_filterpy(ukf, tuning, mask, arrays, m, max(3, repeats // 2))

    with tempfile.TemporaryDirectory() as d:
        totals = [run_estimate(recording, sensors, Path(d) / "e.csv")
                  for _ in range(max(3, repeats // 2))]
    whole_s, live_s = stats(whole, n), stats(live, n)
    fp_s = stats(fp_times, n) if fp_times else None
    readers = _time_decoders(recording, max(3, repeats // 2))
    pf_rows = bench_pf(arrays, rec.truth, max(3, repeats // 2 + 1)) if pf else {}
    return {
        "recording": str(recording), "steps": n, "sensors": sensors,
        "ukf_us_per_step": whole_s["median"], "ukf_live_us_per_step": live_s["median"],
        "filterpy_us_per_step": fp_s["median"] if fp_s else None,
        "speedup_vs_filterpy": fp_s["median"] / whole_s["median"] if fp_s else None,
        "ukf_stats": whole_s, "ukf_live_stats": live_s, "filterpy_stats": fp_s,
        "filterpy_steps_timed": m if fp_s else 0,
        "estimate_total_s": float(np.median([t["total_s"] for t in totals])),
        "estimate_split_s": {k: float(np.median([t[k] for t in totals]))
                             for k in ("read_s", "calc_s", "write_s")},
        "read_s_by_decoder": readers,
        "machine": {"cpu": _cpu_model(), "cores": os.cpu_count(),
                    "python": platform.python_version(), "numpy": np.__version__,
                    "numba": __import__("numba").__version__,
                    "filterpy": _filterpy_version()},
        "integrator": tuning.integrator,
        "augmented_ukf": augmented,
        **pf_rows,
    }


def _time_decoders(recording: Path, repeats: int) -> dict[str, float]:
    """Median seconds to open the recording with each of the reader's decoders: the fast one
    exists only while mcap's own reader is too slow for the ``estimate`` budget."""
    out = {}
    for decoder in ("fast", "mcap"):
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            open_recording(recording, decoder).samples()
            times.append(time.perf_counter() - t)
        out[decoder] = float(np.median(times))
    return out


def _filterpy_version() -> str | None:
    try:
        import filterpy
    except ImportError:
        return None
    return filterpy.__version__


def _time_filterpy(ukf: Ukf, tuning, mask: np.ndarray, arrays: tuple, m: int,
                   repeats: int) -> list[float]:
    """Seconds of filterpy's UKF on the same model, noise and data, over the first ``m``
    steps scaled to the whole recording; [] where filterpy is not installed (it is a dev
    extra: an installed appliance benchmarks without it)."""
    try:
        from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
    except ImportError:
        return []
    u_hold, u_now, z, present, dt = arrays
    n = z.shape[0]
    p, method = ukf.p, ukf.method

    def fx(x, dt, u):
        return np.array(step_scalar(x[0], x[1], x[2], x[3], u[0], u[1], u[2], u[3], dt, p,
                                    method))

    zbuf = np.empty(4)

    def hx(x):
        measure(x, p, zbuf)
        return zbuf[mask].copy()

    out = []
    for _ in range(repeats):
        fp = UnscentedKalmanFilter(4, int(mask.sum()), 1e-3, hx, fx,
                                   MerweScaledSigmaPoints(4, tuning.alpha, tuning.beta,
                                                          tuning.kappa))
        ukf.start(z[0], present[0], u_now[0])
        fp.x, fp.P = ukf.x.copy(), ukf.P.copy()
        R = ukf.R[np.ix_(mask, mask)]
        t = time.perf_counter()
        for k in range(1, m):
            fp.Q = ukf.Q * dt[k]
            fp.predict(dt=dt[k], u=u_hold[k])
            if present[k][mask].all():
                fp.update(z[k][mask], R=R)
        out.append((time.perf_counter() - t) * (n - 1) / (m - 1))
    return out


def format_bench(r: dict) -> str:
    def row(name, s):
        return (f"  {name:<34} {s['median']:10.2f} us/step   (min {s['min']:.2f}, max "
                f"{s['max']:.2f}, {s['repeats']} repeats)")

    m = r["machine"]
    split = r["estimate_split_s"]
    return "\n".join([
        f"boomstate bench on {r['recording']} ({r['steps']} steps, sensors {r['sensors']}, "
        f"{r['integrator']} step)",
        f"  machine: {m['cpu']}, {m['cores']} cores; Python {m['python']}, numpy "
        f"{m['numpy']}, numba {m['numba']}, filterpy {m['filterpy'] or 'not installed'}",
        "",
        row("UKF, whole-run call", r["ukf_stats"]),
        row("UKF, per-sample call (live path)", r["ukf_live_stats"]),
        *([row(f"filterpy UKF ({r['filterpy_steps_timed']} steps)", r["filterpy_stats"]),
           f"  {'speed-up over filterpy':<34} {r['speedup_vs_filterpy']:10.0f}x"]
          if r["filterpy_stats"] else
          ["  filterpy UKF                       not installed (pip install filterpy: the "
           "comparison)"]),
        "  (the crane's 4 states alone, as filterpy runs them; augmented, as shipped:)",
        *[line for s, a in r.get("augmented_ukf", {}).items() for line in (
            row(f"UKF {a['states']} states ({s}), whole-run", a["whole"]),
            row(f"UKF {a['states']} states ({s}), per-sample", a["live"]))],
        "",
        f"  estimate -> CSV, total            {r['estimate_total_s']:10.3f} s   (read "
        f"{split['read_s']:.3f}, calc {split['calc_s']:.3f}, write {split['write_s']:.3f} after "
        "the calc, the rest beside it)",
        "  the paper: 2.2 us per step (86 ms for 39,992 steps), estimate total 0.654 s",
        *([f"  reading it: fast decoder {r['read_s_by_decoder']['fast']:.3f} s, mcap's reader "
           f"{r['read_s_by_decoder']['mcap']:.3f} s (the budget for the whole estimate: 0.3 s)"]
          if "read_s_by_decoder" in r else []),
        *(format_pf(r) if "pf_scaling" in r else []),
    ])
