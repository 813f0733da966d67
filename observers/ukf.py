"""The UKF observer: owns its arrays and calls the kernels; a per-sample and a whole-run call.

The filter's state is the crane's 4 and the augmented unknowns the sensor set can observe
(observers.augment): ``use_sensors`` chooses them. ``x`` and ``P`` are the crane's part (what
every observer reports); ``augmented()`` the rest.
"""

from __future__ import annotations

import numpy as np

from observers import augment as A
from observers.kernels import mismatch as M
from observers.kernels import ukf as K
from observers.kernels import ukf_consistency as C
from observers.kernels import ukf_work as W
from observers.model import layout as L
from observers.model.dynamics import CRANE, ND
from observers.model.params import CraneParams
from observers.protocol import Run
from observers.start import consider_for, floor_from_start, initial_estimate, joint_bounds
from observers.tuning import UkfTuning

#: the payload's place among the unknowns, and its unit in the kernel (ukf_work.AUG_UNIT)
A_PAYLOAD = A.NAMES.index("payload_kg")
PAYLOAD_UNIT = W.AUG_UNIT[A_PAYLOAD]


class Ukf:
    """The UKF on the crane model, augmented per sensor set. ``step`` is the live per-sample
    call (no allocation); ``run`` processes a batch or a whole recording in one jitted loop.
    State stays in place."""

    name = "ukf"

    def __init__(self, params: CraneParams, tuning: UkfTuning):
        self.params, self.tuning = params, tuning
        self.p = params.vector()
        self.R = tuning.R()
        self.method = tuning.method
        self.bounds = joint_bounds(self.p, tuning)
        self.x = np.zeros(4)
        self.P = np.eye(4)
        self.sig = np.zeros((3, W.NSIG, W.NMAX))
        self.mats = np.zeros((6, W.NMAX, W.NMAX))
        self.vecs = np.zeros((W.NV, W.NMAX))
        self._innov = np.full((1, 4), np.nan)
        self.innovation = self._innov[0]
        # the consistency monitor's state (kernels.mismatch), then the unresolved biases'
        self.mon = np.zeros(C.MON_SIZE)
        self.mcfg = np.zeros(M.MC_SIZE)
        self.mcfg[:4] = tuning.consistency
        self.mcfg[M.MC_BIAS_SD] = tuning.aug_prior(("bias_gyro1",))[0]
        self.mcfg[M.MC_PAYLOAD_VAR] = A.payload_consider_variance(self.p, tuning.torque_error[1])
        window, raise_, clear, q_kg = tuning.payload_step  # the payload in the kernel's unit
        self.mcfg[M.MC_STEP_WEIGHT:M.MC_STEP_Q + 1] = (window, raise_, clear,
                                                       q_kg / PAYLOAD_UNIT ** 2)
        self.repairs = 0
        self.divergences = 0
        self.mask = None  # the sensor set, once use_sensors names it
        self._augment(())

    def _augment(self, names: tuple[str, ...], keep: bool = False) -> None:
        """Size the filter for the crane's 4 states and the unknowns ``names``; their
        estimates start from zero with their prior sigma, the crane's part is kept. keep: the
        unknowns estimated before keep their estimates and covariances (the marginal of the
        old estimate, so still positive definite), the new ones start from their priors."""
        before, x_old, p_old = (self.names, self.xa, self.Pa) if keep else ((), None, None)
        self.names = tuple(sorted(names, key=A.NAMES.index))
        n = W.N + len(self.names)
        self.aug = A.index_map(self.names)
        # the augmented unknowns in the kernel's units (ukf_work.AUG_UNIT)
        self.unit = np.array([W.AUG_UNIT[A.NAMES.index(k)] for k in self.names])
        self.w = self.tuning.weights(n)
        self._process_noise()
        self.xa, self.Pa = np.zeros(n), np.zeros((n, n))
        self.xa[:4], self.Pa[:4, :4] = self.x, self.P
        self.Pa[W.N:, W.N:] = np.diag((self.tuning.aug_prior(self.names) / self.unit) ** 2)
        if keep:
            common = [k for k in self.names if k in before]
            src = list(range(W.N)) + [W.N + before.index(k) for k in common]
            dst = list(range(W.N)) + [W.N + self.names.index(k) for k in common]
            self.xa[dst] = x_old[src]
            self.Pa[np.ix_(dst, dst)] = p_old[np.ix_(src, src)]

    def _process_noise(self) -> None:
        """Q for the unknowns and the sensor set: the payload's walk and the rates' noise
        depend on whether both angles are measured, the rates' also on their gyros
        (UkfTuning.Q)."""
        self.Q = self.tuning.Q(self.names, self.mask)
        self.Q[W.N:, W.N:] /= np.outer(self.unit, self.unit)

    def use_sensors(self, mask: np.ndarray) -> None:
        """Estimate what the sensor set ``mask`` can observe (the tuning's augment mode
        "auto"). An unknown both sets estimate keeps its estimate (a payload stays known
        when a sensor is switched off); one new to the set starts from its prior. The end
        stops lie a slack past a stroke's nominal end where the set measures that cylinder
        (start.joint_bounds)."""
        names = A.choose(mask) if self.tuning.augment == "auto" else ()
        if not self.tuning.estimate_wear:
            names = tuple(n for n in names if not n.startswith("wear_"))
        self.mask = np.array(mask, dtype=bool)
        if names != self.names:  # both in the order of A.NAMES (_augment sets Q too)
            self._augment(names, keep=True)
        else:
            self._process_noise()
        consider_for(self.mcfg, mask, self.tuning)
        # where an angle is unmeasured, a held force left the step's torque to that angle too
        # (gyro1,s2: the worst run's NEES coverage 0.79 to 0.58)
        both = bool(mask[L.S1] and mask[L.S2])
        self.mcfg[M.MC_HOLD_NIS] = self.tuning.payload_hold_nis if both else 0.0
        self.bounds = joint_bounds(self.p, self.tuning, mask)

    def reset(self, x0: np.ndarray, P0: np.ndarray) -> None:  # noqa: N803
        self.x[:] = x0
        self.P[:] = P0
        self.mon[:] = 0.0
        self.mon[:2] = (1.0, 0.0)
        self.mon[C.MON_STEP] = 1.0
        self._augment(self.names)

    def payload_into(self, out: np.ndarray) -> None:
        """(estimate kg, variance kg^2) of the payload now into out (2,), NaN where it is not
        estimated: the numbers ukf_run writes for a step (its out_aug, the payload's consider
        variance included), bit for bit."""
        j = self.aug[A_PAYLOAD]
        if j >= 0:
            out[0] = self.xa[j] * PAYLOAD_UNIT
            out[1] = self.Pa[j, j] * PAYLOAD_UNIT ** 2 + self.mcfg[M.MC_PAYLOAD_VAR]
        else:
            out[:] = np.nan

    def augmented(self) -> dict[str, tuple[float, float]]:
        """Each augmented unknown's (estimate, sigma), by name (observers.augment.NAMES)."""
        out = {}
        for i, n in enumerate(self.names):
            v, lift = self.Pa[W.N + i, W.N + i], self._unresolved(n)
            lift += self.mcfg[M.MC_PAYLOAD_VAR] if n == "payload_kg" else 0.0
            sd = np.sqrt(v * self.unit[i] ** 2 + lift) if lift else np.sqrt(v) * self.unit[i]
            out[n] = (float(self.xa[W.N + i] * self.unit[i]), float(sd))
        return out

    def _unresolved(self, name: str) -> float:
        """What the last step's report added to a gyro bias's variance (rad^2/s^2;
        kernels.ukf_consistency.report_unresolved_biases), 0 for the other unknowns."""
        j = ("bias_gyro1", "bias_gyro2").index(name) if name.startswith("bias_") else -1
        return float(self.mon[C.MON_LIFT + j]) if j >= 0 else 0.0

    def start(self, z: np.ndarray, present: np.ndarray, u: np.ndarray) -> None:
        """Initialise from a first sample (see :func:`initial_estimate`); an estimated
        payload starts where the balances put it, when they tell it; with neither angle
        measured, the angles' reported variances keep the spread the pressures allow."""
        j = self.aug[A_PAYLOAD]
        found: dict = {}
        self.reset(*initial_estimate(z, present, u, self.p, self.tuning, found, j >= 0))
        if j >= 0 and "kg" in found:
            self.xa[j] = found["kg"] / PAYLOAD_UNIT
            self.Pa[j, j] = (found["sigma_kg"] / PAYLOAD_UNIT) ** 2
        floor_from_start(self.mcfg, found)

    def step(self, u_hold: np.ndarray, z: np.ndarray, present: np.ndarray, dt: float):
        """One sample: predict over dt (s) with inputs u_hold, update with the present channels
        of z. Returns (flags, nis); the innovation is in ``self.innovation``."""
        flags, nis = K.ukf_sample(CRANE, self.xa, self.Pa, u_hold, z, present, dt, self.p,
                                  self.Q, self.R, self.w, self.bounds, self.method, self.aug,
                                  self.sig, self.mats, self.vecs, self._innov, self.mon,
                                  self.mcfg, self.x, self.P)
        self._count(flags)
        return flags, nis

    def run(self, u_hold, u_now, z, present, dt) -> Run:
        """Many samples in one call: arrays (k, 4), (k, 4), (k, 4), (k, 4) bool, (k,)."""
        k = z.shape[0]
        out = Run(x=np.empty((k, 4)), P=np.empty((k, 4, 4)), innovation=np.empty((k, 4)),
                  nis=np.empty(k), derived=np.empty((k, ND)), flags=np.empty(k, np.uint8),
                  augmented=np.empty((k, 2, W.NA)))
        K.ukf_run(CRANE, self.xa, self.Pa, u_hold, u_now, z, present, dt, self.p, self.Q,
                  self.R, self.w, self.bounds, self.method, self.aug, self.sig, self.mats,
                  self.vecs, self.mon, self.mcfg, out.x, out.P, out.augmented, out.innovation,
                  out.nis, out.derived, out.flags)
        if k:
            self.x[:], self.P[:] = out.x[-1], out.P[-1]
        self.repairs += int(np.count_nonzero(out.flags & K.FLAG_REPAIRED))
        self.divergences += int(np.count_nonzero(out.flags & K.FLAG_DIVERGED))
        return out

    @property
    def mismatch(self) -> bool:
        """Whether the consistency monitor says the model no longer explains the data."""
        return bool(self.mon[1])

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
        d: dict[str, str | int] = {"observer": "ukf", "backend": "cpu"}
        if self.names:
            d["augmented"] = ",".join(self.names)
        return d

    def probe(self) -> Ukf:
        probe = Ukf(self.params, self.tuning)
        probe._augment(self.names)
        return probe
