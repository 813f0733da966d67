"""The UKF observer: owns its arrays and calls the kernels; a per-sample and a whole-run call."""

from __future__ import annotations

import numpy as np

from observers.kernels import ukf as K
from observers.kernels import ukf_work as W
from observers.model.dynamics import CRANE, ND
from observers.model.params import CraneParams
from observers.protocol import Run
from observers.start import initial_estimate, joint_bounds
from observers.tuning import UkfTuning


class Ukf:
    """The UKF on the 4-state crane model. ``step`` is the live per-sample call (no allocation);
    ``run`` processes a batch or a whole recording in one jitted loop. State stays in place."""

    name = "ukf"

    def __init__(self, params: CraneParams, tuning: UkfTuning):
        self.params, self.tuning = params, tuning
        self.p = params.vector()
        self.Q, self.R, self.w = tuning.Q(), tuning.R(), tuning.weights()
        self.method = tuning.method
        self.bounds = joint_bounds(self.p, tuning)
        self.x = np.zeros(4)
        self.P = np.eye(4)
        self.sig = np.zeros((3, W.NSIG, 4))
        self.mats = np.zeros((6, 4, 4))
        self.vecs = np.zeros((W.NV, 4))
        self._innov = np.full((1, 4), np.nan)
        self.innovation = self._innov[0]
        self.repairs = 0
        self.divergences = 0

    def reset(self, x0: np.ndarray, P0: np.ndarray) -> None:  # noqa: N803
        self.x[:] = x0
        self.P[:] = P0

    def start(self, z: np.ndarray, present: np.ndarray, u: np.ndarray) -> None:
        """Initialise from a first sample (see :func:`initial_estimate`)."""
        self.reset(*initial_estimate(z, present, u, self.p, self.tuning))

    def step(self, u_hold: np.ndarray, z: np.ndarray, present: np.ndarray, dt: float):
        """One sample: predict over dt (s) with inputs u_hold, update with the present channels
        of z. Returns (flags, nis); the innovation is in ``self.innovation``."""
        flags, nis = K.ukf_step(CRANE, self.x, self.P, u_hold, z, present, dt, self.p, self.Q,
                                self.R, self.w, self.bounds, self.method, self.sig, self.mats,
                                self.vecs, self._innov, 0)
        self._count(flags)
        return flags, nis

    def run(self, u_hold, u_now, z, present, dt) -> Run:
        """Many samples in one call: arrays (k, 4), (k, 4), (k, 4), (k, 4) bool, (k,)."""
        k = z.shape[0]
        out = Run(x=np.empty((k, 4)), P=np.empty((k, 4, 4)), innovation=np.empty((k, 4)),
                     nis=np.empty(k), derived=np.empty((k, ND)), flags=np.empty(k, np.uint8))
        K.ukf_run(CRANE, self.x, self.P, u_hold, u_now, z, present, dt, self.p, self.Q,
                  self.R, self.w, self.bounds, self.method, self.sig, self.mats, self.vecs,
                  out.x, out.P, out.innovation, out.nis, out.derived, out.flags)
        self.repairs += int(np.count_nonzero(out.flags & K.FLAG_REPAIRED))
        self.divergences += int(np.count_nonzero(out.flags & K.FLAG_DIVERGED))
        return out

    def _count(self, flags: int) -> None:
        if flags & K.FLAG_REPAIRED:
            self.repairs += 1
        if flags & K.FLAG_DIVERGED:
            self.divergences += 1

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        return self.x, self.P

    def counters(self) -> dict[str, int | float]:
        return {"divergences": self.divergences, "cholesky_repairs": self.repairs}

    def describe(self) -> dict[str, str | int]:
        return {"observer": "ukf", "backend": "cpu"}

    def probe(self) -> Ukf:
        return Ukf(self.params, self.tuning)
