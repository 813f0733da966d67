"""The digital twin: the 8-state plant driven through the work cycle, with sensor models.

Seeded: the same settings give the same samples, bit for bit (numpy's PCG64 stream, drawn in a
fixed order: biases first, then white noise per channel, then dropouts).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from appliance.core.channels import CHANNELS, SENSOR_DTYPE, TRUTH_DTYPE
from appliance.core.errors import ConfigError
from drivers.twin.conditions import (
    check_schedule,
    payload_at,
    payload_segments,
    perturbed_params,
)
from drivers.twin.plant import cylinder_lengths, plant_run
from drivers.twin.work_cycle import work_cycle_commands
from observers.model import layout as L
from observers.model.dynamics import holding_forces
from observers.model.params import CraneParams, load_params

START_THETA1_DEG = 15.0
START_THETA2_DEG = -100.0
PRECHARGE_PA = 30e5  # the chamber not needed for holding starts at 30 bar


@dataclass(frozen=True)
class TwinSettings:
    """What a simulated run depends on, besides the crane parameters."""

    seed: int = 1
    duration_s: float = 40.0
    rate_hz: float = 1000.0
    substeps: int = 2          # RK4 substeps per sample: 0.5 ms at 1 kHz
    payload_kg: float = 0.0
    noise_scale: float = 1.0   # multiplies every white-noise sigma
    bias_scale: float = 1.0    # multiplies every per-run bias sigma; 0 switches biases off
    dropout: float = 0.0       # probability that a channel is absent in a sample
    spool_lag: bool = False    # first-order spool lag (valve.spool_time_constant)
    quantise: bool = True
    #: payload steps (time s, mass kg) during the run: a log gripped and released; payload_kg
    #: holds before the first step
    payload_schedule: tuple[tuple[float, float], ...] = ()
    friction_scale: tuple[float, float] = (1.0, 1.0)  # lift, tilt cylinder: wear (1: as new)
    perturbation: float = 0.0  # plant parameters drawn this many stated uncertainties away
    #: the perturbation's draw (which crane), apart from the sensors' (None: the seed's): the
    #: same crane on another day, with other sensor biases and noise
    plant_seed: int | None = None

    def __post_init__(self):
        checks = [
            ("duration_s", self.duration_s > 0 and math.isfinite(self.duration_s), "> 0"),
            ("rate_hz", 1 <= self.rate_hz <= 100_000, "in [1, 100000]"),
            ("substeps", isinstance(self.substeps, int) and 1 <= self.substeps <= 1000,
             "an integer in [1, 1000]"),
            ("payload_kg", 0 <= self.payload_kg <= 2000, "in [0, 2000] kg"),
            ("noise_scale", 0 <= self.noise_scale <= 1e3, ">= 0"),
            ("bias_scale", 0 <= self.bias_scale <= 1e3, ">= 0"),
            ("dropout", 0 <= self.dropout < 1, "in [0, 1)"),
            ("friction_scale", len(self.friction_scale) == 2
             and all(0 <= f <= 100 for f in self.friction_scale), "two factors in [0, 100]"),
            ("perturbation", 0 <= self.perturbation <= 5, "in [0, 5]"),
            ("plant_seed", self.plant_seed is None or (isinstance(self.plant_seed, int)
                                                        and self.plant_seed >= 0),
             "an integer >= 0"),
        ]
        for name, ok, want in checks:
            if not ok:
                raise ConfigError(f"twin setting '{name}' must be {want}, got "
                                  f"{getattr(self, name)!r}")
        object.__setattr__(self, "payload_schedule", check_schedule(self.payload_schedule))
        object.__setattr__(self, "friction_scale", tuple(float(f) for f in self.friction_scale))

    @property
    def n_samples(self) -> int:
        return int(round(self.duration_s * self.rate_hz)) + 1

    def as_metadata(self) -> dict[str, str]:
        """Every setting as text; the conditions only where they differ from the nominal
        crane (so a nominal run's metadata reads as it always has)."""
        nominal = TwinSettings()
        return {k: repr(v) for k, v in asdict(self).items()
                if k not in CONDITIONS or v != getattr(nominal, k)}

    def payload(self, t_s: np.ndarray) -> np.ndarray:
        """The true payload (kg) at the times t_s (s)."""
        return payload_at(self.payload_kg, self.payload_schedule, t_s)


#: the settings that make the plant differ from the nominal crane (besides the payload)
CONDITIONS = ("payload_schedule", "friction_scale", "perturbation", "plant_seed")


def plant_params(params: CraneParams, settings: TwinSettings) -> CraneParams:
    """The crane the plant is: the nominal parameters, perturbed as the settings say."""
    seed = settings.seed if settings.plant_seed is None else settings.plant_seed
    return perturbed_params(params, settings.perturbation, seed)


def plant_vector(params: CraneParams, settings: TwinSettings,
                 payload_kg: float | None = None) -> np.ndarray:
    """The parameter vector the plant runs on: payload folded in (the settings' first one
    unless given), spool lag on or off."""
    kg = settings.payload_kg if payload_kg is None else payload_kg
    p = plant_params(params, settings).with_payload(kg).vector()
    if not settings.spool_lag:
        p[L.TAU_V] = 0.0
    return p


def initial_state(p: np.ndarray, theta1: float, theta2: float) -> np.ndarray:
    """Static equilibrium at rest: the unneeded chamber at 30 bar, the other one solved."""
    f1, f2 = holding_forces(theta1, theta2, p)
    aa, ab = p[L.AREA_A], p[L.AREA_B]
    q = np.zeros(L.NQ)
    q[L.Q_TH1], q[L.Q_TH2] = theta1, theta2
    q[L.Q_P1A], q[L.Q_P1B] = (f1 + PRECHARGE_PA * ab) / aa, PRECHARGE_PA
    q[L.Q_P2A], q[L.Q_P2B] = PRECHARGE_PA, (PRECHARGE_PA * aa - f2) / ab
    if min(q[L.Q_P1A], q[L.Q_P2B]) < 0:
        raise ConfigError("the start posture cannot be held with a 30 bar pre-charge")
    return q


def simulate(settings: TwinSettings, params: CraneParams | None = None):
    """Run the work cycle; returns (sensors, truth) structured arrays of n_samples rows."""
    params = params or load_params()
    n, dt = settings.n_samples, 1.0 / settings.rate_hz
    t_ns = np.round(np.arange(n) * (1e9 / settings.rate_hz)).astype(np.int64)
    cmds = work_cycle_commands(t_ns * 1e-9)
    segments = payload_segments(settings.payload_kg, settings.payload_schedule, t_ns)
    vectors = {kg: plant_vector(params, settings, kg) for _, _, kg in segments}
    p = vectors[segments[0][2]]
    q0 = initial_state(p, math.radians(START_THETA1_DEG), math.radians(START_THETA2_DEG))
    q = np.empty((n, L.NQ))
    wear = np.array(settings.friction_scale, dtype=np.float64)
    # one plant run per payload: the state carries over a step, the mass changes at once
    for a, b, kg in segments:
        plant_run(q0, cmds[a:b + 1], dt, settings.substeps, vectors[kg], wear, q[a:b + 1])
        q0 = q[b].copy()
    if not np.all(np.isfinite(q)):
        raise ConfigError("the twin diverged: try more substeps")
    truth = np.zeros(n, dtype=TRUTH_DTYPE)
    truth["t_ns"] = t_ns
    truth["theta1"], truth["omega1"] = q[:, L.Q_TH1], q[:, L.Q_OM1]
    truth["theta2"], truth["omega2"] = q[:, L.Q_TH2], q[:, L.Q_OM2]
    for i, c in enumerate(("p1a", "p1b", "p2a", "p2b")):
        truth[c] = q[:, L.Q_P1A + i]
    truth["u1"], truth["u2"] = cmds[:, 0], cmds[:, 1]
    sensors = SensorModel(params, settings).measure(truth, p)
    return sensors, truth


class SensorModel:
    """Noise, per-run bias, quantisation and dropout of each sensor (crane-model section 4.6)."""

    def __init__(self, params: CraneParams, settings: TwinSettings):
        self.params, self.settings = params, settings

    def measure(self, truth: np.ndarray, p: np.ndarray) -> np.ndarray:
        v, st = self.params.values, self.settings
        rng = np.random.default_rng(st.seed)
        n = truth.shape[0]
        gyro_bias = rng.normal(0.0, v["sensors.gyro_bias"] * st.bias_scale, 2)
        p_bias = rng.normal(0.0, v["sensors.pressure_bias"] * st.bias_scale, 4)
        out = np.zeros(n, dtype=SENSOR_DTYPE)
        out["t_ns"], out["seq"] = truth["t_ns"], np.arange(n)
        s1, s2 = np.empty(n), np.empty(n)
        cylinder_lengths(truth["theta1"], truth["theta2"], p, s1, s2)
        sn = v["sensors.position_noise"] * st.noise_scale
        gn = v["sensors.gyro_noise"] * st.noise_scale
        pn = v["sensors.pressure_noise"] * st.noise_scale
        out["s1"] = s1 + rng.normal(0.0, sn, n)
        out["s2"] = s2 + rng.normal(0.0, sn, n)
        out["gyro1"] = truth["omega1"] + gyro_bias[0] + rng.normal(0.0, gn, n)
        out["gyro2"] = truth["omega1"] + truth["omega2"] + gyro_bias[1] + rng.normal(0.0, gn, n)
        for i, c in enumerate(("p1a", "p1b", "p2a", "p2b")):
            out[c] = truth[c] + p_bias[i] + rng.normal(0.0, pn, n)
        if st.quantise:
            res = v["sensors.position_resolution"]
            if res > 0:
                for c in ("s1", "s2"):
                    out[c] = np.round(out[c] / res) * res
            fs = v["sensors.pressure_full_scale"]
            lsb = fs / 2 ** int(v["sensors.pressure_bits"])
            for c in ("p1a", "p1b", "p2a", "p2b"):
                out[c] = np.clip(np.round(out[c] / lsb), 0, 2 ** int(v["sensors.pressure_bits"])
                                 - 1) * lsb
        if st.dropout > 0:
            for c in CHANNELS:
                out[c][rng.random(n) < st.dropout] = np.nan
        return out


class TwinSource:
    """The twin as a source of samples: the simulated run, served n samples at a time.

    ``read(n)`` returns the next n samples and their truth (SENSOR_DTYPE, TRUTH_DTYPE rows). The
    run repeats every ``duration_s`` while time and sequence numbers keep counting, so a source
    can run for hours; the first period equals :func:`simulate` with the same settings.
    """

    def __init__(self, settings: TwinSettings, params: CraneParams | None = None):
        self.settings = settings
        self.params = params or load_params()
        sensors, truth = simulate(settings, self.params)
        self._sensors, self._truth = sensors, truth
        self._period = settings.n_samples - 1
        self._k = 0
        self.counters = {"received": 0}

    def read(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Next n samples and their truth rows; time and sequence keep counting across cycles."""
        idx = (self._k + np.arange(n)) % self._period
        s, t = self._sensors[idx].copy(), self._truth[idx].copy()
        step_ns = int(round(1e9 / self.settings.rate_hz))
        s["seq"] = self._k + np.arange(n)
        s["t_ns"] = s["seq"] * step_ns
        t["t_ns"] = s["t_ns"]
        self._k += n
        self.counters["received"] += n
        return s, t

    def close(self) -> None:
        """Nothing to release; present so the twin is used like every other source."""

