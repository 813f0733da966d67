"""The UKF observer: owns its arrays and calls the kernels; a per-sample and a whole-run call."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from appliance.errors import ConfigError
from appliance.types import MEASUREMENT_CHANNELS
from observers.kernels import layout as L
from observers.kernels import ukf as K
from observers.kernels.geometry import lift_angle, lift_length, tilt_angle, tilt_length
from observers.kernels.model import ND, static_residual
from observers.params import CraneParams
from observers.tuning import UkfTuning

# operating ranges searched when an angle must come from the static torque balance
THETA1_RANGE = (math.radians(-24.0), math.radians(91.0))
THETA2_RANGE = (math.radians(-170.0), math.radians(-2.0))


def joint_bounds(p: np.ndarray, tuning: UkfTuning) -> np.ndarray:
    """[theta1 lo, hi, theta2 lo, hi, largest |omega|]: the lift stroke's ends, the tilt
    stroke's retracted end and the jib touching the boom (THETA2_RANGE), the tuning's rate."""
    t1a = lift_angle(p[L.L1MIN], p)
    t1b = lift_angle(p[L.L1MIN] + p[L.H1], p)
    t2_hi = tilt_angle(p[L.L2MIN], p)
    return np.array([min(t1a, t1b), max(t1a, t1b), THETA2_RANGE[0], t2_hi, tuning.max_rate])


def parse_sensor_set(text: str) -> np.ndarray:
    """'gyro1,s2' -> mask of the measurement channels (s1, s2, gyro1, gyro2); 'all', 'none'."""
    text = text.strip()
    if text == "all":
        return np.ones(4, dtype=np.bool_)
    mask = np.zeros(4, dtype=np.bool_)
    if text in ("", "none"):
        return mask
    for name in text.split(","):
        name = name.strip()
        if name not in MEASUREMENT_CHANNELS:
            raise ConfigError(f"unknown sensor {name!r}: choose from "
                              f"{', '.join(MEASUREMENT_CHANNELS)} (or all, none)")
        mask[MEASUREMENT_CHANNELS.index(name)] = True
    return mask


def format_sensor_set(mask: np.ndarray) -> str:
    names = [c for c, on in zip(MEASUREMENT_CHANNELS, mask, strict=True) if on]
    return ",".join(names) if names else "none"


def _balance_root(fn, lo: float, hi: float) -> float:
    """The root of fn on [lo, hi] nearest the middle of the range (grid, then bisection)."""
    grid = np.linspace(lo, hi, 241)
    vals = np.array([fn(t) for t in grid])
    roots = np.flatnonzero(np.sign(vals[:-1]) * np.sign(vals[1:]) <= 0)
    if roots.size == 0:
        return float(grid[np.argmin(np.abs(vals))])
    i = roots[np.argmin(np.abs(roots - grid.size // 2))]
    a, b = grid[i], grid[i + 1]
    for _ in range(60):
        m = 0.5 * (a + b)
        if np.sign(fn(m)) == np.sign(fn(a)):
            a = m
        else:
            b = m
    return 0.5 * (a + b)


def initial_estimate(z: np.ndarray, present: np.ndarray, u: np.ndarray, p: np.ndarray,
                     tuning: UkfTuning) -> tuple[np.ndarray, np.ndarray]:
    """x0, P0 from the first sample: angles from the cylinders where measured, else from the
    static torque balance of the measured pressures; rates from the gyros, else zero."""
    sig = np.array(tuning.p0_sigma)
    r = np.array(tuning.r_sigma)
    x = np.zeros(4)
    var = sig**2
    th1 = lift_angle(z[L.S1], p) if present[L.S1] else math.nan
    th2 = tilt_angle(z[L.S2], p) if present[L.S2] else math.nan
    if math.isfinite(th1):  # sigma_theta = sigma_s / |ds/dtheta| at the measured angle
        var[L.TH1] = (r[L.S1] / abs(lift_length(th1, p)[1])) ** 2
    if math.isfinite(th2):
        var[L.TH2] = (r[L.S2] / abs(tilt_length(th2, p)[1])) ** 2
    t1 = th1 if math.isfinite(th1) else 0.5 * sum(THETA1_RANGE)
    t2 = th2 if math.isfinite(th2) else 0.5 * sum(THETA2_RANGE)
    for _ in range(4):  # alternate: each unknown angle from its own joint's balance
        if not math.isfinite(th2):
            t2 = _balance_root(lambda t, a=t1: static_residual(a, t, u, p)[1], *THETA2_RANGE)
        if not math.isfinite(th1):
            t1 = _balance_root(lambda t, b=t2: static_residual(t, b, u, p)[0], *THETA1_RANGE)
    x[L.TH1], x[L.TH2] = t1, t2
    if present[L.GYRO1]:
        x[L.OM1], var[L.OM1] = z[L.GYRO1], r[L.GYRO1] ** 2
    if present[L.GYRO2]:
        x[L.OM2] = z[L.GYRO2] - x[L.OM1]
        var[L.OM2] = r[L.GYRO2] ** 2 + (var[L.OM1] if present[L.GYRO1] else sig[1] ** 2)
    return x, np.diag(var)


@dataclass
class UkfRun:
    """Per-step outputs of a run: state (n, 4), covariance (n, 4, 4), innovation (n, 4; NaN for
    absent channels), NIS (n; NaN when nothing was measured), derived outputs (n, ND), flags."""

    x: np.ndarray
    P: np.ndarray
    innovation: np.ndarray
    nis: np.ndarray
    derived: np.ndarray
    flags: np.ndarray

    @property
    def sigma(self) -> np.ndarray:
        return np.sqrt(np.einsum("kii->ki", self.P))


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
        self.sig = np.zeros((3, K.NSIG, 4))
        self.mats = np.zeros((6, 4, 4))
        self.vecs = np.zeros((K.NV, 4))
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
        flags, nis = K.ukf_step(K.CRANE, self.x, self.P, u_hold, z, present, dt, self.p, self.Q,
                                self.R, self.w, self.bounds, self.method, self.sig, self.mats,
                                self.vecs, self._innov, 0)
        self._count(flags)
        return flags, nis

    def run(self, u_hold, u_now, z, present, dt) -> UkfRun:
        """Many samples in one call: arrays (k, 4), (k, 4), (k, 4), (k, 4) bool, (k,)."""
        k = z.shape[0]
        out = UkfRun(x=np.empty((k, 4)), P=np.empty((k, 4, 4)), innovation=np.empty((k, 4)),
                     nis=np.empty(k), derived=np.empty((k, ND)), flags=np.empty(k, np.uint8))
        K.ukf_run(K.CRANE, self.x, self.P, u_hold, u_now, z, present, dt, self.p, self.Q,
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
