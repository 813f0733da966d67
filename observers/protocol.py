"""What every observer is: the ``Observer`` protocol the UKF, the CPU particle filter and the
CUDA one implement, and ``Run``, the per-step record of a whole-run call.

The live loop, ``estimate``, replay and the benchmarks hold an observer only through this
protocol: they never ask which filter it is.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from observers.augment import NAMES

#: the flag bit an observer sets on a step while its consistency monitor says the model no
#: longer explains the data (the UKF's: observers.kernels.ukf.monitor); a bit no observer
#: uses for anything else (the particle filter's are 2, 4, 8 and 16)
FLAG_MISMATCH = 32


@dataclass
class Run:
    """Per-step outputs of a run: state (n, 4), covariance (n, 4, 4), innovation (n, 4; NaN for
    absent channels), NIS (n; NaN when nothing was measured), derived outputs (n, ND), flags
    (n,), the effective sample size (n,) where the observer has particles (else None), and
    the augmented unknowns' estimates and variances (n, 2, <= 7 in the order of
    observers.augment.NAMES; NaN where not estimated) where the observer has them."""

    x: np.ndarray
    P: np.ndarray
    innovation: np.ndarray
    nis: np.ndarray
    derived: np.ndarray
    flags: np.ndarray
    ess: np.ndarray | None = None
    augmented: np.ndarray | None = None

    @property
    def sigma(self) -> np.ndarray:
        return np.sqrt(np.einsum("kii->ki", self.P))

    def unknown(self, name: str) -> tuple[np.ndarray, np.ndarray] | None:
        """An augmented unknown's (estimate, sigma) per step (observers.augment.NAMES), or
        None where the observer did not estimate it."""
        i = NAMES.index(name)
        if (self.augmented is None or i >= self.augmented.shape[2]
                or not np.isfinite(self.augmented[:, 0, i]).any()):
            return None
        return self.augmented[:, 0, i], np.sqrt(self.augmented[:, 1, i])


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

    def use_sensors(self, mask: np.ndarray) -> None:
        """Configure for the sensor set ``mask`` (s1, s2, gyro1, gyro2): the UKF augments its
        state with what that set can observe (observers.augment)."""

    def augmented(self) -> dict[str, tuple[float, float]]:
        """Each augmented unknown's (estimate, sigma) by name; empty where there are none."""

    def payload_into(self, out: np.ndarray) -> None:
        """The payload's (estimate kg, variance kg^2) after the last step into out (2,), as
        ``run`` gives it in Run.augmented; NaN where it is not estimated."""

    def describe(self) -> dict[str, str | int]:
        """What a report, a recording, an event and a snapshot say about the observer:
        'observer', 'backend' and, for the particle filter, particles, seed, threads,
        resampling (and the device on a GPU)."""

    def probe(self) -> Observer:
        """A small copy of the same kind and backend, to load its kernels on (warm-up)."""
