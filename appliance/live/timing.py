"""Sliding-window timing of the estimation loop: compute time and end-to-end latency."""

from __future__ import annotations

import math

import numpy as np

DEADLINE_NS = 1_000_000  # a sample must be estimated within 1 ms of its arrival


def percentiles(a: np.ndarray, q: tuple[float, ...]) -> list[float]:
    """np.percentile(a, q) of a non-empty array (its default, linear method, by its own
    formulas: the same values) from one partition and scalar arithmetic, without its general
    machinery: the summary is built for every snapshot (10 a second to each screen) on the
    control thread, while the estimator waits for the interpreter, and np.percentile took
    most of the snapshot's time."""
    n = a.size
    at = []
    for p in q:
        v = (n - 1) * (p / 100.0)
        lo = n - 1 if v >= n - 1 else max(math.floor(v), 0)
        at.append((v, lo, min(lo + 1, n - 1)))
    part = np.partition(a, sorted({0, n - 1, *(i for _, lo, hi in at for i in (lo, hi))}))
    out = []
    for v, lo, hi in at:
        below, above = part[lo].item(), part[hi].item()
        t, diff = v - lo, above - below
        out.append(float(above - diff * (1 - t) if t >= 0.5 else below + diff * t))
    return out


class StepTimes:
    """The last ``window`` steps' compute time and latency (ns) in preallocated rings."""

    def __init__(self, window: int = 10_000):
        self.window = window
        self.compute = np.zeros(window, np.int64)
        self.latency = np.zeros(window, np.int64)
        self.n = 0
        self.deadline_misses = 0
        self.max_latency_ns = 0

    def add(self, compute_ns: int, latency_ns: int) -> None:
        i = self.n % self.window
        self.compute[i] = compute_ns
        self.latency[i] = latency_ns
        self.n += 1
        if latency_ns > DEADLINE_NS:
            self.deadline_misses += 1
        if latency_ns > self.max_latency_ns:
            self.max_latency_ns = latency_ns

    def recent(self, arr: np.ndarray, last: int) -> np.ndarray:
        k = min(self.n, self.window, last)
        if k == 0:
            return arr[:0]
        end = self.n % self.window
        if end >= k:
            return arr[end - k:end]
        return np.concatenate((arr[self.window - (k - end):], arr[:end]))

    def summary(self, last: int = 1000) -> dict[str, float]:
        """p50/p99/max of compute time and latency over the last ``last`` steps, in us."""
        out = {}
        for name, arr in (("compute", self.compute), ("latency", self.latency)):
            r = self.recent(arr, last)
            if r.size:
                p50, p99 = percentiles(r, (50.0, 99.0))
                out.update({f"{name}_p50_us": p50 / 1e3, f"{name}_p99_us": p99 / 1e3,
                            f"{name}_max_us": float(r.max()) / 1e3})
            else:
                out.update(dict.fromkeys((f"{name}_p50_us", f"{name}_p99_us",
                                          f"{name}_max_us"), float("nan")))
        out["deadline_misses"] = self.deadline_misses
        out["steps"] = self.n
        return out
