"""What every observer is: the ``Observer`` protocol the UKF, the CPU particle filter and the
CUDA one implement, and ``Run``, the per-step record of a whole-run call.

The live loop, ``estimate``, replay and the benchmarks hold an observer only through this
protocol: they never ask which filter it is.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass
class Run:
    """Per-step outputs of a run: state (n, 4), covariance (n, 4, 4), innovation (n, 4; NaN for
    absent channels), NIS (n; NaN when nothing was measured), derived outputs (n, ND), flags
    (n,), and the effective sample size (n,) where the observer has particles (else None)."""

    x: np.ndarray
    P: np.ndarray
    innovation: np.ndarray
    nis: np.ndarray
    derived: np.ndarray
    flags: np.ndarray
    ess: np.ndarray | None = None

    @property
    def sigma(self) -> np.ndarray:
        return np.sqrt(np.einsum("kii->ki", self.P))


class Observer(Protocol):
    """A state observer of the crane.

    ``x`` (4,), ``P`` (4, 4) and ``innovation`` (4,) are the current estimate, updated in place
    by ``step`` and ``run``; ``p`` is the parameter vector, ``params`` and ``tuning`` what it
    was built from, ``name`` 'ukf' or 'pf'.
    """

    name: str
    p: np.ndarray
    x: np.ndarray
    P: np.ndarray
    innovation: np.ndarray

    def reset(self, x0: np.ndarray, P0: np.ndarray) -> None:  # noqa: N803
        """Restart from the estimate (x0, P0)."""

    def start(self, z: np.ndarray, present: np.ndarray, u: np.ndarray) -> None:
        """Restart from a first sample (observers.start.initial_estimate)."""

    def step(self, u_hold: np.ndarray, z: np.ndarray, present: np.ndarray,
             dt: float) -> tuple[int, float]:
        """One sample: predict over dt (s), update with the present channels; (flags, NIS)."""

    def run(self, u_hold: np.ndarray, u_now: np.ndarray, z: np.ndarray, present: np.ndarray,
            dt: np.ndarray) -> Run:
        """Many samples in one call: arrays (k, 4), (k, 4), (k, 4), (k, 4) bool, (k,)."""

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """The current (x, P), as the observer's own arrays (copy to keep)."""

    def counters(self) -> dict[str, int | float]:
        """The observer's own health counters: divergences, and Cholesky repairs or the
        particle filter's resamples, recoveries and effective sample size."""

    def describe(self) -> dict[str, str | int]:
        """What a report, a recording, an event and a snapshot say about the observer:
        'observer', 'backend' and, for the particle filter, particles, seed, threads,
        resampling (and the device on a GPU)."""

    def probe(self) -> Observer:
        """A small copy of the same kind and backend, to load its kernels on (warm-up)."""
