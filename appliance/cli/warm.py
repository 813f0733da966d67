"""``boomstate warm``: compile every kernel into the cache before it is needed, the slow ones
side by side on the cores there are.

A cold cache costs minutes (on a 2-core machine the particle filter's kernels about four, the
UKF's about two), and each first user pays them in turn: the first estimate, the first live
sample, every worker of an evaluation. Compiled here in parallel processes, they are loaded
from the cache by everything after (appliance.core.jit keys the cache on the kernels' source).
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor

#: one task a process: the particle filter's kernels, the UKF's, and the rest (the live
#: loop's, the recording readers' and writer's, the twin's, the observability analysis')
TASKS = ("pf", "ukf", "rest")


def warm_task(task: str) -> float:
    """Load or compile one task's kernels; returns the seconds it took."""
    t0 = time.perf_counter()
    if task in ("pf", "ukf"):
        from observers.factory import make_observer, warm_up

        warm_up(make_observer(task, particles=64 if task == "pf" else None,
                              backend="serial" if task == "pf" else None))
    elif task == "rest":
        _warm_rest()
    else:
        raise ValueError(f"unknown warm task {task!r}")
    return time.perf_counter() - t0


def _warm_rest() -> None:
    import numpy as np

    from appliance.live import loop_kernels
    from appliance.recording import csv_splice, mcap_scan
    from appliance.recording.files import load
    from appliance.recording.reference import reference_recording
    from drivers.twin.source import TwinSettings, simulate
    from observers.model.params import load_params
    from observers.observability import analyse

    loop_kernels.warm()
    csv_splice.warm()
    mcap_scan.warm()
    load(reference_recording())
    sensors, truth = simulate(TwinSettings(seed=1, duration_s=0.3))
    analyse(truth, sensors, load_params(), np.ones(4, np.bool_), window_s=0.1, every_s=0.2)


def cmd_warm(a: argparse.Namespace) -> int:
    jobs = max(1, min(a.jobs or os.cpu_count() or 1, len(TASKS)))
    t0 = time.perf_counter()
    # spawned: a fork of a process whose numba threads have run (OpenMP) is not safe
    with ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn")) as ex:
        for task, s in zip(TASKS, ex.map(warm_task, TASKS), strict=True):
            print(f"  {task:5} kernels ready in {s:6.1f} s", flush=True)
    print(f"kernel cache warm in {time.perf_counter() - t0:.1f} s ({jobs} processes)")
    return 0


def register(sub) -> None:
    sp = sub.add_parser("warm", help="compile every kernel into the cache, on all cores")
    sp.add_argument("--jobs", type=int, help="processes (default: one per core, at most 3)")
    sp.set_defaults(func=cmd_warm)
