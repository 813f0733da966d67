"""Sliding-window timing of the estimation loop: compute time and end-to-end latency."""

from __future__ import annotations

import numpy as np

DEADLINE_NS = 1_000_000  # a sample must be estimated within 1 ms of its arrival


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
                p50, p99 = np.percentile(r, (50, 99))
                out.update({f"{name}_p50_us": p50 / 1e3, f"{name}_p99_us": p99 / 1e3,
                            f"{name}_max_us": float(r.max()) / 1e3})
            else:
                out.update(dict.fromkeys((f"{name}_p50_us", f"{name}_p99_us",
                                          f"{name}_max_us"), float("nan")))
        out["deadline_misses"] = self.deadline_misses
        out["steps"] = self.n
        return out
