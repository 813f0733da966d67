"""The particle filter observer: owns the particle set and work arrays, calls the kernels.

Backends: "serial" runs the kernel on one thread, "parallel" on all of numba's threads; "cpu"
picks parallel from the tuning's parallel_min_particles up (and on a machine with more than one
core); serial and parallel give the same bits. "cuda" runs the same algorithm, with the same
random streams, in the CUDA C library (observers/cuda: it agrees with the CPU to rounding per
step, not bit for bit); "auto" is cuda where the library loads and a GPU is present, else cpu.

On the CPU backends every particle also carries the unknowns the sensor set can observe, as
the UKF's state does (the tuning's [pf.augment]): the payload, the measured gyros' biases and,
where both angles are measured, the lumped cylinder forces (observers.augment.choose_sampled
says why not otherwise), and run the consistency monitor (kernels.mismatch: while the model
no longer explains the data the cloud is spread, and its covariance widened, as the UKF's).
For the first seconds of sensor time after start() a gyro bias whose angle is measured walks
faster (the tuning's [pf.augment.start]): a run splits its batch where that schedule ends.
The CUDA library runs the crane's 4 states alone, without the monitor.

``step`` is the live per-sample call (no allocation: it copies the sample into one-row buffers
and runs the same loop as ``run``); ``run`` processes a batch or a whole recording in one
jitted loop. A run is reproducible from its seed, and serial and parallel give the same bits.
"""

from __future__ import annotations

import math
import os

import numba
import numpy as np

from appliance.core.errors import ConfigError
from observers import augment as AUG
from observers.kernels import mismatch as M
from observers.kernels import pf as K
from observers.kernels.pf_run import pf_prior, pf_run
from observers.kernels.resample import block_count
from observers.model.dynamics import CRANE, ND
from observers.model.params import CraneParams
from observers.protocol import Run
from observers.start import consider_for, floor_from_start, initial_estimate, joint_bounds
from observers.tuning import MAX_PARTICLES, MIN_PARTICLES, PfTuning


def choose_backend(tuning: PfTuning, n: int, backend: str | None = None) -> str:
    """'serial', 'parallel' or 'cuda' for n particles: as asked, or by the tuning (auto: the
    GPU where there is one; cpu: parallel from parallel_min_particles up)."""
    b = backend or tuning.backend
    if b == "auto":
        from observers.cuda.binding import gpu_available

        b = "cuda" if gpu_available() else "cpu"
    if b == "cpu":
        return "parallel" if n >= tuning.parallel_min_particles and (os.cpu_count() or 1) > 1 \
            else "serial"
    if b not in ("serial", "parallel", "cuda"):
        raise ConfigError(f"unknown particle filter backend {b!r}: auto, cpu, serial, parallel "
                          "or cuda")
    return b


#: the payload's place among the unknowns (observers.augment.NAMES)
A_PAYLOAD = AUG.NAMES.index("payload_kg")
#: the unknowns a particle can carry, in the order of its columns: all but the cylinders'
#: wear (augment.choose_sampled)
CARRIED = AUG.NAMES[:K.NA]


class ParticleFilter:
    """SIR particle filter on the crane model and the unknowns its sensors can observe (see
    observers.kernels.pf)."""

    name = "pf"

    def __init__(self, params: CraneParams, tuning: PfTuning, particles: int | None = None,
                 seed: int | None = None, backend: str | None = None):
        n = tuning.particles if particles is None else int(particles)
        if not MIN_PARTICLES <= n <= MAX_PARTICLES:
            raise ConfigError(f"particle count must be in [{MIN_PARTICLES}, {MAX_PARTICLES}], "
                              f"got {n}")
        seed = tuning.seed if seed is None else int(seed)
        if not 0 <= seed < 2**64:
            raise ConfigError(f"seed must be in [0, 2^64), got {seed}")
        self.params, self.tuning, self.n, self.seed = params, tuning, n, seed
        self.backend = choose_backend(tuning, n, backend)
        self.threads = numba.config.NUMBA_NUM_THREADS if self.backend == "parallel" else 1
        self.model = CRANE
        self.p = params.vector()
        self.bounds = joint_bounds(self.p, tuning)
        self.qsd = np.sqrt(np.array(tuning.q, dtype=np.float64))
        self.rinv = 1.0 / np.array(tuning.r_sigma, dtype=np.float64) ** 2
        m = 0 if self.backend == "cuda" else n  # on the GPU the library owns the set
        self.XX, self.GG = np.zeros((2, m, 4)), np.zeros((2, m, K.NG))  # two buffers
        # the unknowns: no columns until use_sensors asks for some (see _augment)
        self.names: tuple[str, ...] = ()
        self.AA = np.zeros((2, m, 0))
        self.qa, self.sda = np.zeros(K.NQA), np.zeros(K.NA)
        # the start-up schedule (the tuning's [pf.augment.start]): qa_start's walks for the
        # first start_s of sensor time after start(); t_start: the sensor time run since then
        self.qa_start, self.start_s, self.t_start = self.qa.copy(), tuning.aug_bias_start[0], 0.0
        # the consistency monitor's settings (raising at inf: off) and the consider term's
        # torque errors (use_sensors): kernels.mismatch
        self.mcfg = np.zeros(M.MC_SIZE)
        self.mcfg[:4] = tuning.consistency or (1.0, math.inf, 1.0, 1.0)
        self.mcfg[M.MC_PAYLOAD_VAR] = AUG.payload_consider_variance(self.p, tuning.torque_error[1])
        self.mcfg[M.MC_STEP_WEIGHT:M.MC_STEP_CLEAR + 1] = tuning.payload_step[:3]  # its jumps: qa
        self.lw, self.ew, self.cs = np.zeros(m), np.zeros(m), np.zeros(m)
        self.idx = np.zeros(m, dtype=np.int64)
        self.blk = np.zeros((block_count(m) + 1, K.NB_COLS))
        self.wk = np.zeros(29)
        self.st = np.zeros(5, dtype=np.int64)  # step, counters, current buffer
        # lwc, last estimate (4), pending roughening (4), 1 / total, then the unknowns' last
        # estimate (5), the payload's roughening, the gyro biases' variances and gains (2, 2),
        # the consistency monitor's state (2) and widening (4): kernels.pf_unknowns' FS_*
        self.fs = np.zeros(K.NFS)
        # one-sample buffers for the live call
        self._u, self._z = np.zeros((1, 4)), np.zeros((1, 4))
        self._mask, self._dt = np.zeros((1, 4), dtype=np.bool_), np.zeros(1)
        self._x, self._P = np.zeros((1, 4)), np.zeros((1, 4, 4))
        self._innov, self._nis, self._ess = np.zeros((1, 4)), np.zeros(1), np.zeros(1)
        self._derived, self._flags = np.zeros((1, ND)), np.zeros(1, dtype=np.uint8)
        self._aug = np.full((1, 2, K.NA), np.nan)
        self.x, self.P, self.innovation = self._x[0], self._P[0], self._innov[0]
        self.engine = self._engine() if self.backend == "cuda" else None
        self.device = self.engine.device if self.engine is not None else ""
        if self.engine is not None:  # the library keeps the counters and scalars
            self.st, self.fs = self.engine.st[0], self.engine.fs[0]

    def _engine(self):
        from observers.cuda.binding import Engine

        t = self.tuning
        if t.resampling != "systematic":
            raise ConfigError(f"the cuda particle filter resamples systematically only, not "
                              f"{t.resampling!r}")
        return Engine(self.n, self.p, self.qsd, self.rinv, self.bounds, t.method,
                      t.resample_threshold, t.roughening, [self.seed])

    @property
    def X(self) -> np.ndarray:  # noqa: N802
        """The particle states (N, 4), a view of the current buffer (a copy from the GPU)."""
        if self.engine is not None:
            return self.engine.particles()[0]
        return self.XX[self.st[4]]

    @property
    def G(self) -> np.ndarray:  # noqa: N802
        return self.GG[self.st[4]]

    # counters kept by the kernels
    @property
    def steps(self) -> int:
        return int(self.st[0])

    @property
    def resamples(self) -> int:
        return int(self.st[1])

    @property
    def recoveries(self) -> int:
        return int(self.st[2])

    @property
    def divergences(self) -> int:
        return int(self.st[3])

    @property
    def ess(self) -> float:
        return float(self._ess[0])

    @property
    def mismatch(self) -> bool:
        """Whether the consistency monitor says the model no longer explains the data (the
        CPU backends run it)."""
        return self.engine is None and bool(self.fs[K.FS_MON + M.MON_RAISED])

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        return self.x, self.P

    def use_sensors(self, mask: np.ndarray) -> None:
        """Carry the unknowns the sensor set ``mask`` can observe (the tuning's augment mode
        "auto", CPU backends; observers.augment.choose_sampled). One both sets estimate keeps
        every particle's value; one new to the set is drawn from its prior; one the set cannot
        see is dropped. The end stops lie a slack past a stroke's nominal end where the set
        measures that cylinder (start.joint_bounds)."""
        auto = self.tuning.augment == "auto" and self.engine is None
        names = AUG.choose_sampled(mask) if auto else ()
        if names != self.names:
            self._augment(names)
        self._walks(mask)
        if self.engine is None:  # the CUDA backend reports no consider term
            consider_for(self.mcfg, mask, self.tuning)
        self.bounds = joint_bounds(self.p, self.tuning, mask)
        if self.engine is not None:
            self.engine.set_bounds(self.bounds)

    def _augment(self, names: tuple[str, ...]) -> None:
        new = [n for n in names if n not in self.names]
        self.names = names
        self.qa, self.sda = self.tuning.aug_noise(names)
        self.qa_start = self.qa.copy()
        if not names:
            self.AA = np.zeros((2, self.n, 0))
            self.fs[K.FS_AUG:K.FS_MON] = 0.0
            self._aug[:] = np.nan
            return
        if self.AA.shape[2] == 0:
            self.AA = np.zeros((2, self.n, K.NA))
        cur = self.AA[self.st[4]]
        for i, n in enumerate(CARRIED):
            if n not in names or n in new:  # dropped, or to be drawn from its prior
                cur[:, i] = 0.0
                self.fs[K.FS_AUG + i] = 0.0
                if i >= K.A_B1:  # a gyro bias: its shared conditional variance
                    self.fs[K.FS_PB + i - K.A_B1] = 0.0
        sd_new = np.array([self.sda[i] if n in new else 0.0 for i, n in enumerate(CARRIED)])
        K.draw_unknowns(cur, sd_new, self.fs, self.p, np.uint64(self.seed),
                        np.uint64(self.st[0]))
        self._mark(self._aug)

    def _walks(self, mask: np.ndarray) -> None:
        """The unknowns' walks for the sensor set mask (a gyro bias's: is its angle seen?),
        while the crane runs and in the start-up schedule."""
        self.qa = self.tuning.aug_noise(self.names, mask)[0]
        self.qa_start = self.tuning.aug_noise(self.names, mask, start=True)[0]

    def _mark(self, aug: np.ndarray) -> None:
        """NaN in the columns of the unknowns not estimated (aug (k, 2, NA))."""
        for i, n in enumerate(CARRIED):
            if n not in self.names:
                aug[:, :, i] = np.nan

    def payload_into(self, out: np.ndarray) -> None:
        """(estimate kg, variance kg^2) of the payload after the last step into out (2,),
        NaN where it is not carried: what run() gives for that step."""
        if "payload_kg" in self.names:
            out[:] = self._aug[0, :, A_PAYLOAD]
        else:
            out[:] = np.nan

    def augmented(self) -> dict[str, tuple[float, float]]:
        """Each carried unknown's (estimate, sigma), by name (observers.augment.NAMES)."""
        out = {}
        for i, n in enumerate(CARRIED):
            if n in self.names:
                m, v = self._aug[0, 0, i], self._aug[0, 1, i]
                if not np.isfinite(m):  # before the first step: the prior
                    m, v = 0.0, self.sda[i] ** 2
                out[n] = (float(m), float(np.sqrt(max(v, 0.0))))
        return out

    def counters(self) -> dict[str, int | float]:
        return {"divergences": self.divergences, "resamples": self.resamples,
                "recoveries": self.recoveries, "ess": self.ess}

    def describe(self) -> dict[str, str | int]:
        return {"observer": "pf", "particles": self.n, "seed": self.seed,
                "backend": self.backend, "threads": self.threads,
                "resampling": self.tuning.resampling,
                **({"augmented": ",".join(self.names)} if self.names else {}),
                **({"device": self.device} if self.backend == "cuda" else {})}

    def probe(self) -> ParticleFilter:
        probe = ParticleFilter(self.params, self.tuning, particles=16, backend=self.backend)
        probe._augment(self.names)
        return probe

    def weights(self) -> np.ndarray:
        """The normalised weights of the current particle set (a new array)."""
        lw = self.engine.particles()[1] if self.engine is not None else self.lw
        w = np.exp(lw - self.fs[0])
        return w / w.sum()

    def reset(self, x0: np.ndarray, P0: np.ndarray) -> None:  # noqa: N803
        """Draw the prior N(x0, diag(P0)) and restart the step counter (so the streams)."""
        sd0 = np.sqrt(np.diag(P0)).astype(np.float64)
        if self.engine is not None:
            self.engine.reset(np.asarray(x0, np.float64), sd0)
            self.x[:] = x0
            self.P[:] = P0
            return
        self.st[:] = 0
        self.t_start = 0.0
        self.fs[K.FS_AUG:] = 0.0  # the unknowns' prior mean (pf_prior sets their variances)
        pf_prior(self.model, self.XX[0], self.GG[0], self.AA[0], self.lw, self.ew, self.blk,
                 self.fs, np.asarray(x0, np.float64), sd0, self.sda, self.p, self.bounds,
                 np.uint64(self.seed))
        self._aug[:] = np.nan
        self.fs[0] = math.log(self.n)
        self.fs[1:5] = x0
        self.fs[5:9] = 0.0
        self.fs[9] = 1.0 / self.n
        self.x[:] = x0
        self.P[:] = P0

    def start(self, z: np.ndarray, present: np.ndarray, u: np.ndarray) -> None:
        """Initialise from a first sample (as the UKF does: see initial_estimate); the
        particles' payloads are drawn around where the balances put it, when they tell it,
        and with neither angle measured the angles' reported variances keep the spread the
        pressures allow (the CPU backends: the CUDA one carries no unknowns). The cloud
        itself starts at the balance roots, not over that spread: drawn over it, 1024
        particles lost the data (NIS per channel 96 to 430) on 10 of the suite's 12 empty-
        hook cranes with the gyros alone."""
        cpu = self.engine is None
        found: dict = {}
        x0, P0 = initial_estimate(z, present, u, self.p, self.tuning, found,
                                  "payload_kg" in self.names and cpu, pose_start=False)
        self.reset(x0, P0)
        if "kg" in found and "payload_kg" in self.names and cpu:
            self.fs[K.FS_AUG + A_PAYLOAD] = found["kg"]
        floor_from_start(self.mcfg, found)  # none on CUDA: its torque errors stay off

    def step(self, u_hold: np.ndarray, z: np.ndarray, present: np.ndarray, dt: float):
        """One sample; returns (flags, nis). Estimate in ``x``, ``P``, ``innovation``."""
        self._u[0], self._z[0], self._mask[0], self._dt[0] = u_hold, z, present, dt
        self._call(self._u, self._u, self._z, self._mask, self._dt, self._x, self._P,
                   self._aug, self._innov, self._nis, self._ess, self._derived, self._flags)
        return int(self._flags[0]), float(self._nis[0])

    def run(self, u_hold, u_now, z, present, dt) -> Run:
        """Many samples in one call: arrays (k, 4), (k, 4), (k, 4), (k, 4) bool, (k,)."""
        k = z.shape[0]
        out = Run(x=np.empty((k, 4)), P=np.empty((k, 4, 4)), innovation=np.empty((k, 4)),
                  nis=np.empty(k), derived=np.zeros((k, ND)), flags=np.empty(k, np.uint8),
                  ess=np.empty(k), augmented=np.full((k, 2, K.NA), np.nan))
        self._call(u_hold, u_now, z, present, dt, out.x, out.P, out.augmented, out.innovation,
                   out.nis, out.ess, out.derived, out.flags)
        self._mark(out.augmented)
        if k:
            self.x[:], self.P[:] = out.x[-1], out.P[-1]
            self._ess[0] = out.ess[-1]
            self._aug[0] = out.augmented[-1]
        return out

    def _call(self, u_hold, u_now, z, present, dt, x, P, aug, innov, nis, ess, derived,  # noqa: N803
              flags):
        if self.engine is not None:
            self.engine.run(u_hold, u_now, z, present, dt, x, P, innov, nis, ess, derived,
                            flags)
            return
        before = numba.get_num_threads()  # per calling thread in numba
        if before != self.threads:
            numba.set_num_threads(self.threads)
        try:
            rows = (u_hold, u_now, z, present, dt, x, P, aug, innov, nis, ess, derived, flags)
            j = self._in_start(dt)
            if j == 0 or j == dt.shape[0]:  # one walk for all: no slices (the live step)
                self._kernel(self.qa_start if j else self.qa, *rows)
            else:
                self._kernel(self.qa_start, *(a[:j] for a in rows))
                self._kernel(self.qa, *(a[j:] for a in rows))
        finally:
            if before != self.threads:
                numba.set_num_threads(before)

    def _in_start(self, dt: np.ndarray) -> int:
        """How many of the next steps (their periods dt) begin inside the start-up schedule;
        counts their sensor time into t_start (past the schedule's end it need not count on).
        The steps are counted one by one, so that a run and the same samples stepped one at a
        time split at the same step."""
        t, j, k = self.t_start, 0, dt.shape[0]
        while j < k and t < self.start_s:
            t += dt[j]
            j += 1
        self.t_start = t
        return j

    def _kernel(self, qa, u_hold, u_now, z, present, dt, x, P, aug, innov, nis, ess,  # noqa: N803
                derived, flags):
        t = self.tuning
        pf_run(self.model, self.XX, self.AA, self.GG, self.lw, self.ew, self.cs, self.idx,
               self.blk, self.wk, self.st, self.fs, u_hold, u_now, z, present, dt,
               self.p, self.qsd, qa, self.mcfg, self.rinv, self.bounds, t.method,
               np.uint64(self.seed), t.scheme, t.resample_threshold, t.roughening,
               x, P, aug, innov, nis, ess, derived, flags)
