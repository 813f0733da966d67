"""The observers' tuning (observers.toml): loaded, validated and frozen."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from appliance.core.errors import ConfigError
from observers.model.dynamics import EULER, HEUN, RK4
from observers.model.params import read_toml

INTEGRATORS = {"euler": EULER, "heun": HEUN, "rk4": RK4}
Q_KEYS = ("q_theta1_rad2_per_s", "q_omega1_rad2_per_s3", "q_theta2_rad2_per_s",
          "q_omega2_rad2_per_s3")
#: the rates' process noise where the rate's angle (s1; s2) is measured and its gyro is
#: not (0: q); the names are those of the version that took them with both angles only
Q_ANGLES_MEASURED_KEYS = ("q_omega1_angles_measured_rad2_per_s3",
                          "q_omega2_angles_measured_rad2_per_s3")
R_KEYS = ("sigma_s1_m", "sigma_s2_m", "sigma_gyro1_rad_per_s", "sigma_gyro2_rad_per_s")
P0_KEYS = ("theta1_rad", "omega1_rad_per_s", "theta2_rad", "omega2_rad_per_s")
#: the augmented unknowns' keys (observers.augment.NAMES: forces, payload, gyro biases)
AUG_Q_KEYS = ("force_n2_per_s", "payload_kg2_per_s", "gyro_bias_rad2_per_s3")
AUG_P0_KEYS = ("force_n", "payload_kg", "gyro_bias_rad_per_s")
#: the UKF's keys of a cylinder's wear (the particle filter does not carry it)
WEAR_Q_KEY, WEAR_P0_KEY = "wear_per_s", "wear"
AUGMENT_MODES = ("auto", "off")
MONITOR_KEYS = ("window_s", "raise_nis", "clear_nis", "widen_per_step")
PAYLOAD_STEP_KEYS = ("window_s", "raise_nis", "clear_nis")


@dataclass(frozen=True)
class UkfTuning:
    """UKF settings: sigma-point scaling, integrator, Q (per second), R and initial sigmas."""

    alpha: float
    beta: float
    kappa: float
    integrator: str
    q: tuple[float, float, float, float]
    r_sigma: tuple[float, float, float, float]
    p0_sigma: tuple[float, float, float, float]
    max_rate: float = 1.0  # rad/s; bounds the rate variance (far above the crane's 0.3 rad/s)
    #: "auto": augment what the sensor set can observe (observers.augment); "off": never
    augment: str = "off"
    #: random-walk densities and prior sigmas of a lumped force, the payload, a gyro bias and
    #: a cylinder's wear (its friction's scale beyond the nominal, so 0 for a new one)
    aug_q: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    aug_p0_sigma: tuple[float, float, float, float] = (1000.0, 200.0, 3.5e-3, 2.0)
    #: the payload's random walk where both angles are measured (0: aug_q's everywhere)
    aug_q_payload_angles_measured: float = 0.0
    #: the rates' (omega1, omega2) process noise where the rate's angle is measured (s1; s2)
    #: and its gyro is not (0: q's)
    q_rates_angles_measured: tuple[float, float] = (0.0, 0.0)
    #: whether "auto" takes the cylinders' wear where the sensor set can tell it
    estimate_wear: bool = True
    #: the consistency monitor: window (s), NIS per channel that raises and clears the
    #: mismatch, the largest covariance widening per step (observers.kernels.ukf.monitor)
    consistency: tuple[float, float, float, float] = (0.5, 3.0, 1.5, 1.01)
    #: the payload-step detector: window (s), NIS per channel that raises and clears it, the
    #: payload's walk (kg^2/s) while raised, 0: off (kernels.ukf_consistency.follow_payload_step)
    payload_step: tuple[float, float, float, float] = (0.05, 2.0, 1.2, 0.0)
    #: where both angles are measured, the NIS per channel above which a step's update holds
    #: the lumped forces and the wear, as it does while the detector is raised (0: never;
    #: kernels.ukf_work.correct_holding)
    payload_hold_nis: float = 0.0
    #: the torque error (N m) the model may make on joints 1 and 2: it adds to
    #: the reported variance of an angle no sensor measures (ukf_consistency.consider_variance)
    torque_error: tuple[float, float] = (0.0, 0.0)

    @property
    def method(self) -> int:
        return INTEGRATORS[self.integrator]

    def Q(self, names: tuple[str, ...] = (), mask=None) -> np.ndarray:  # noqa: N802
        """Process noise per second of the crane's state and the augmented ``names`` with the
        sensor set ``mask`` (s1, s2, gyro1, gyro2; None: before one is named). With both
        angles measured the payload walks as aug_q_payload_angles_measured says (where an
        angle is unmeasured the payload also takes up that angle's torque error while it
        settles, and needs the quicker walk). A rate whose angle its cylinder measures and
        whose gyro is not measured takes q_rates_angles_measured: the lumped forces (and,
        with both angles, the wear) take up the model's torque errors, and at the default
        value the rates' sigma was about twice their errors (s1,s2; omega2 with gyro1,s2). A
        rate its gyro measures has its sigma from the gyro, and a smaller noise there only
        moved the unexplained acceleration into the payload (with all four sensors its worst
        stretch 15.1 to 19.0 kg on the suite)."""
        crane = list(self.q)
        q = [self.aug_q[_aug_kind(n)] for n in names]
        if mask is not None and mask[0] and mask[1]:  # s1 and s2
            if self.aug_q_payload_angles_measured and "payload_kg" in names:
                q[names.index("payload_kg")] = self.aug_q_payload_angles_measured
        if mask is not None:
            for i, v, cyl, gyro in zip((1, 3), self.q_rates_angles_measured, mask[:2], mask[2:],
                                       strict=True):
                if v and cyl and not gyro:
                    crane[i] = v
        return np.diag(np.array(crane + q, dtype=np.float64))

    def aug_prior(self, names: tuple[str, ...]) -> np.ndarray:
        """The prior sigma of each augmented unknown in ``names``."""
        return np.array([self.aug_p0_sigma[_aug_kind(n)] for n in names], dtype=np.float64)

    def R(self) -> np.ndarray:  # noqa: N802
        return np.diag(np.array(self.r_sigma, dtype=np.float64) ** 2)

    def weights(self, n: int = 4) -> np.ndarray:
        """[Wm0, Wc0, Wi, gamma] of the scaled sigma points."""
        lam = self.alpha**2 * (n + self.kappa) - n
        return np.array([lam / (n + lam), lam / (n + lam) + 1 - self.alpha**2 + self.beta,
                         1 / (2 * (n + lam)), math.sqrt(n + lam)])


def _aug_kind(name: str) -> int:
    """0: a lumped force, 1: the payload, 2: a gyro bias, 3: a cylinder's wear
    (observers.augment.NAMES)."""
    return {"force": 0, "paylo": 1, "bias_": 2, "wear_": 3}[name[:5]]


RESAMPLING = {"systematic": 0, "stratified": 1, "residual": 2}
BACKENDS = ("auto", "cpu", "serial", "parallel", "cuda")


@dataclass(frozen=True)
class PfTuning:
    """Particle filter settings: particle count, seed, resampling, roughening, noise."""

    particles: int
    seed: int
    resampling: str
    #: resample when ESS < threshold N; 1.0 means every step (the paper's SIR)
    resample_threshold: float
    roughening: float
    integrator: str
    q: tuple[float, float, float, float]
    r_sigma: tuple[float, float, float, float]
    p0_sigma: tuple[float, float, float, float]
    max_rate: float
    backend: str = "auto"
    #: with backend auto, the smallest N that runs in parallel over particle blocks
    parallel_min_particles: int = 512
    #: "auto": carry the unknowns the sensor set can observe (observers.augment), as the UKF
    #: does, on the CPU backends; "off": the crane's 4 states alone
    augment: str = "off"
    #: random-walk densities and prior sigmas of a lumped force, the payload, a gyro bias
    aug_q: tuple[float, float, float] = (0.0, 0.0, 0.0)
    aug_p0_sigma: tuple[float, float, float] = (1000.0, 200.0, 3.5e-3)
    #: a gyro bias's random walk where the angle its gyro integrates is measured (gyro1: s1;
    #: gyro2, the jib's absolute rate: s1 and s2); 0: aug_q's everywhere (see aug_noise)
    aug_q_bias_angle_measured: float = 0.0
    #: the start-up schedule: for its first duration (s of sensor time after start) such a
    #: bias walks at the second value instead (rad^2/s^3; a duration of 0: no schedule)
    aug_bias_start: tuple[float, float] = (0.0, 0.0)
    #: how often (per second) a particle's payload, and its forces, are drawn afresh
    aug_jump: float = 0.0
    #: the payload-step detector: window (s), NIS per channel that raises and clears it, how
    #: often a particle's payload is drawn afresh while it is raised (per second; 0: off)
    payload_step: tuple[float, float, float, float] = (0.05, 2.0, 1.2, 0.0)
    #: the torque errors (N m) of the consider term for an unmeasured angle (as the UKF's)
    torque_error: tuple[float, float] = (0.0, 0.0)
    #: the consistency monitor as the UKF's (window, raise, clear, widen), on the CPU backends;
    #: None: off
    consistency: tuple[float, float, float, float] | None = None

    def aug_noise(self, names: tuple[str, ...], mask=None,
                  start: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """The kernel's qa (kernels.pf_unknowns: each unknown's random walk as the sqrt of its
        density, the jumps' rate, the prior's sigma: the jumps' for the forces and the
        payload, the bound's for a gyro bias) and the prior sigmas, in the order of
        observers.augment.NAMES; zero for an unknown not in ``names``.

        A gyro bias whose angle the sensor set ``mask`` measures walks faster: there the
        angle's drift tells the bias from the rate, and a bias that keeps learning follows
        after the cloud's ancestors have merged; where the angle is unmeasured, so quick a bias
        takes up the rate error of a wrong pose (the suite with gyro1,s2: NEES coverage 0.42
        with the slow walk, 0.14 with the quick one everywhere). The payload's quick jumps
        while a step is seen (payload_step) only where both angles are measured: elsewhere a
        payload drawn afresh moves the unmeasured angle that balances with it (the suite with
        gyro1,s2: 0.83 (worst 0.48) without them, 0.81 (0.34) with them). With ``start``, the
        start-up schedule's walk for such a bias (aug_bias_start), where there is one."""
        from observers.augment import NAMES
        from observers.kernels.pf_unknowns import A_B1, NA, NQA, QA_JUMP, QA_SD, QA_STEP_JUMP
        from observers.model import layout as L

        qa, sd = np.zeros(NQA), np.zeros(NA)
        qa[QA_JUMP] = self.aug_jump
        seen = mask is not None and bool(mask[L.S1])
        angle_measured = (seen, seen and bool(mask[L.S2]))  # gyro1's angle, gyro2's
        qa[QA_STEP_JUMP] = self.payload_step[3] if angle_measured[1] else 0.0
        for i, n in enumerate(NAMES[:NA]):  # what a particle carries: not the wear
            if n in names:
                kind = _aug_kind(n)
                q = self.aug_q[kind]
                if kind == 2 and angle_measured[i - A_B1] and self.aug_q_bias_angle_measured:
                    q = self.aug_q_bias_angle_measured
                    if start and self.aug_bias_start[0] > 0.0:
                        q = self.aug_bias_start[1]
                qa[i] = math.sqrt(q)
                sd[i] = self.aug_p0_sigma[kind]
                qa[QA_SD + i] = sd[i]
        return qa, sd

    @property
    def method(self) -> int:
        return INTEGRATORS[self.integrator]

    @property
    def scheme(self) -> int:
        return RESAMPLING[self.resampling]

    def with_values(self, **kw) -> PfTuning:
        return replace(self, **kw)

    def as_the_gpu_runs(self) -> PfTuning:
        """The filter the CUDA library runs: the crane's 4 states alone, without the consider
        term or the consistency monitor (a CPU filter to compare a GPU one with)."""
        return replace(self, augment="off", torque_error=(0.0, 0.0), consistency=None)


class _Reader:
    """Typed access to one table of a tuning file; errors name the file and the key."""

    def __init__(self, doc: dict, origin: str, key: str, parent: str = ""):
        self.name = f"{parent}.{key}" if parent else key
        t = doc.get(key)
        if not isinstance(t, dict):
            raise ConfigError(f"{origin}: missing table [{self.name}]")
        self.table, self.origin = t, origin

    def sub(self, key: str) -> _Reader:
        return _Reader(self.table, self.origin, key, self.name)

    def num(self, key: str, positive: bool = True) -> float:
        v = self.table.get(key)
        if not isinstance(v, int | float) or isinstance(v, bool) or not math.isfinite(v):
            raise ConfigError(f"{self.origin}: '{self.name}.{key}' must be a number, got {v!r}")
        if positive and v <= 0:
            raise ConfigError(f"{self.origin}: '{self.name}.{key}' must be > 0, got {v!r}")
        return float(v)

    def nonneg(self, key: str) -> float:
        v = self.num(key, positive=False)
        if v < 0:
            raise ConfigError(f"{self.origin}: '{self.name}.{key}' must be >= 0, got {v!r}")
        return v

    def integer(self, key: str, lo: int, hi: int) -> int:
        v = self.table.get(key)
        if not isinstance(v, int) or isinstance(v, bool) or not lo <= v <= hi:
            raise ConfigError(f"{self.origin}: '{self.name}.{key}' must be an integer in "
                              f"[{lo}, {hi}], got {v!r}")
        return v

    def choice(self, key: str, choices) -> str:
        v = self.table.get(key)
        if v not in choices:
            raise ConfigError(f"{self.origin}: '{self.name}.{key}' must be one of "
                              f"{', '.join(choices)}, got {v!r}")
        return v

    def four(self, table: str, keys: tuple[str, ...], positive: bool = True):
        t = self.sub(table)
        return tuple(t.num(k) if positive else t.nonneg(k) for k in keys)

    def unknowns(self, wear: bool = False) -> dict:
        """The [<filter>.augment] table: mode, random walks and prior sigmas (with wear: a
        cylinder's wear's too)."""
        a = self.sub("augment")
        q_keys = AUG_Q_KEYS + ((WEAR_Q_KEY,) if wear else ())
        p0_keys = AUG_P0_KEYS + ((WEAR_P0_KEY,) if wear else ())
        return {"augment": a.choice("mode", AUGMENT_MODES),
                "aug_q": a.four("process_noise", q_keys, positive=False),
                "aug_p0_sigma": a.four("initial_sigma", p0_keys)}

    def augment(self) -> dict:
        """The [ukf.augment] table, the consistency monitor and the model error."""
        a = self.sub("augment")
        wear = a.table.get("estimate_wear")
        if not isinstance(wear, bool):
            raise ConfigError(f"{self.origin}: '{a.name}.estimate_wear' must be true or false, "
                              f"got {wear!r}")
        return {"torque_error": self.torque_error(), **self.unknowns(wear=True),
                "aug_q_payload_angles_measured": a.sub("process_noise").nonneg(
                    "payload_angles_measured_kg2_per_s"),
                "estimate_wear": wear, "consistency": self.consistency(),
                "payload_step": self.payload_step("payload_kg2_per_s"),
                "payload_hold_nis": a.sub("payload_step").nonneg("hold_nis")}

    def payload_step(self, what: str) -> tuple[float, float, float, float]:
        """The [<filter>.augment.payload_step] table: the detector's window (s), raising and
        clearing NIS, and ``what`` it does while raised (the UKF's payload walk in kg^2/s,
        the particle filter's payload jumps per second; 0: off)."""
        t = self.sub("augment").sub("payload_step")
        window, raise_, clear = (t.num(k) for k in PAYLOAD_STEP_KEYS)
        if not clear < raise_:
            raise ConfigError(f"{self.origin}: [{t.name}] needs clear_nis < raise_nis, got "
                              f"{clear}, {raise_}")
        return window, raise_, clear, t.nonneg(what)

    def consistency(self) -> tuple[float, float, float, float]:
        """The [<filter>.consistency] table: the monitor's window (s), raising and clearing
        NIS, the largest widening per step."""
        c = self.sub("consistency")
        window, raise_, clear, widen = (c.num(k) for k in MONITOR_KEYS)
        if not clear < raise_ or widen < 1.0:
            raise ConfigError(f"{self.origin}: [{c.name}] needs clear_nis < raise_nis and "
                              f"widen_per_step >= 1, got {clear}, {raise_}, {widen}")
        return window, raise_, clear, widen

    def torque_error(self) -> tuple[float, float]:
        """The [<filter>.model_error] table: the torque errors on joints 1 and 2 (N m)."""
        e = self.sub("model_error")
        return e.nonneg("torque_joint1_n_m"), e.nonneg("torque_joint2_n_m")


def load_tuning(path: str | Path | None = None) -> UkfTuning:
    """Read the [ukf] table of a tuning file (the shipped observers.toml when None)."""
    doc, origin = read_toml(path, "observers.toml", "observers")
    u = _Reader(doc, origin, "ukf")
    alpha = u.num("alpha")
    if alpha > 1:
        raise ConfigError(f"{origin}: 'ukf.alpha' must be in (0, 1], got {alpha}")
    kappa = u.num("kappa", positive=False)
    if 4 + alpha**2 * (4 + kappa) - 4 <= 0:
        raise ConfigError(f"{origin}: 'ukf.kappa' makes n + lambda <= 0")
    return UkfTuning(
        alpha=alpha, beta=u.num("beta", positive=False), kappa=kappa,
        integrator=u.choice("integrator", INTEGRATORS),
        q=u.four("process_noise", Q_KEYS),
        q_rates_angles_measured=tuple(u.sub("process_noise").nonneg(k)
                                      for k in Q_ANGLES_MEASURED_KEYS),
        r_sigma=u.four("measurement_noise", R_KEYS),
        p0_sigma=u.four("initial_sigma", P0_KEYS),
        max_rate=u.num("max_rate_rad_per_s"),
        **u.augment(),
    )


#: particle counts the filter accepts
MIN_PARTICLES, MAX_PARTICLES = 16, 10_000_000


def load_pf_tuning(path: str | Path | None = None) -> PfTuning:
    """Read the [pf] table of a tuning file (the shipped observers.toml when None)."""
    doc, origin = read_toml(path, "observers.toml", "observers")
    f = _Reader(doc, origin, "pf")
    thr = f.table.get("resample_threshold")
    if thr == "always":
        threshold = 1.0
    else:
        threshold = f.num("resample_threshold")
        if threshold > 1.0:
            raise ConfigError(f"{origin}: 'pf.resample_threshold' must be in (0, 1] or "
                              f"\"always\", got {thr!r}")
    return PfTuning(
        particles=f.integer("particles", MIN_PARTICLES, MAX_PARTICLES),
        seed=f.integer("seed", 0, 2**63 - 1),
        resampling=f.choice("resampling", RESAMPLING),
        resample_threshold=threshold,
        roughening=f.nonneg("roughening"),
        integrator=f.choice("integrator", INTEGRATORS),
        q=f.four("process_noise", Q_KEYS, positive=False),
        r_sigma=f.four("measurement_noise", R_KEYS),
        p0_sigma=f.four("initial_sigma", P0_KEYS),
        max_rate=f.num("max_rate_rad_per_s"),
        backend=f.choice("backend", BACKENDS),
        parallel_min_particles=f.integer("parallel_min_particles", 1, MAX_PARTICLES),
        **f.unknowns(), aug_jump=f.sub("augment").nonneg("jump_per_s"),
        payload_step=f.payload_step("jump_per_s"),
        aug_q_bias_angle_measured=f.sub("augment").sub("process_noise").nonneg(
            "gyro_bias_angle_measured_rad2_per_s3"),
        aug_bias_start=(f.sub("augment").sub("start").nonneg("duration_s"),
                        f.sub("augment").sub("start").nonneg(
                            "gyro_bias_angle_measured_rad2_per_s3")),
        torque_error=f.torque_error(),
        consistency=(f.consistency() if f.sub("consistency").choice("mode", ("on", "off"))
                     == "on" else None),
    )
