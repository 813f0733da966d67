"""Summary of repeated timings: median, min and max per step, in microseconds."""

import time

import numpy as np


def stats(seconds: list[float], steps: int) -> dict:
    us = np.array(seconds) / steps * 1e6
    return {"median": float(np.median(us)), "min": float(us.min()), "max": float(us.max()),
            "repeats": len(seconds)}


def time_live(observer, arrays, steps: int, repeats: int) -> list[float]:
    """Seconds for ``steps`` per-sample calls (the live path) from a fresh start, per repeat."""
    u_hold, u_now, z, present, dt = arrays
    times = []
    for _ in range(repeats):
        observer.start(z[0], present[0], u_now[0])
        step = observer.step
        t = time.perf_counter()
        for k in range(steps):
            step(u_hold[k], z[k], present[k], dt[k])
        times.append(time.perf_counter() - t)
    return times
