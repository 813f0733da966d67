"""The observers' tuning (observers.toml): loaded, validated and frozen."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from appliance.errors import ConfigError
from observers.kernels.model import EULER, HEUN, RK4
from observers.params import read_toml

INTEGRATORS = {"euler": EULER, "heun": HEUN, "rk4": RK4}
Q_KEYS = ("q_theta1_rad2_per_s", "q_omega1_rad2_per_s3", "q_theta2_rad2_per_s",
          "q_omega2_rad2_per_s3")
R_KEYS = ("sigma_s1_m", "sigma_s2_m", "sigma_gyro1_rad_per_s", "sigma_gyro2_rad_per_s")
P0_KEYS = ("theta1_rad", "omega1_rad_per_s", "theta2_rad", "omega2_rad_per_s")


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

    @property
    def method(self) -> int:
        return INTEGRATORS[self.integrator]

    def Q(self) -> np.ndarray:  # noqa: N802 (the maths name)
        return np.diag(np.array(self.q, dtype=np.float64))

    def R(self) -> np.ndarray:  # noqa: N802
        return np.diag(np.array(self.r_sigma, dtype=np.float64) ** 2)

    def weights(self, n: int = 4) -> np.ndarray:
        """[Wm0, Wc0, Wi, gamma] of the scaled sigma points."""
        lam = self.alpha**2 * (n + self.kappa) - n
        return np.array([lam / (n + lam), lam / (n + lam) + 1 - self.alpha**2 + self.beta,
                         1 / (2 * (n + lam)), math.sqrt(n + lam)])


def load_tuning(path: str | Path | None = None) -> UkfTuning:
    """Read the [ukf] table of a tuning file (the shipped observers.toml when None)."""
    doc, origin = read_toml(path, "observers.toml")
    u = doc.get("ukf")
    if not isinstance(u, dict):
        raise ConfigError(f"{origin}: missing table [ukf]")

    def num(table: dict, key: str, where: str, positive: bool = True) -> float:
        v = table.get(key)
        if not isinstance(v, int | float) or isinstance(v, bool) or not math.isfinite(v):
            raise ConfigError(f"{origin}: '{where}.{key}' must be a number, got {v!r}")
        if positive and v <= 0:
            raise ConfigError(f"{origin}: '{where}.{key}' must be > 0, got {v!r}")
        return float(v)

    def section(name: str) -> dict:
        t = u.get(name)
        if not isinstance(t, dict):
            raise ConfigError(f"{origin}: missing table [ukf.{name}]")
        return t

    alpha = num(u, "alpha", "ukf")
    if alpha > 1:
        raise ConfigError(f"{origin}: 'ukf.alpha' must be in (0, 1], got {alpha}")
    kappa = num(u, "kappa", "ukf", positive=False)
    if 4 + alpha**2 * (4 + kappa) - 4 <= 0:
        raise ConfigError(f"{origin}: 'ukf.kappa' makes n + lambda <= 0")
    integrator = u.get("integrator")
    if integrator not in INTEGRATORS:
        raise ConfigError(f"{origin}: 'ukf.integrator' must be one of "
                          f"{', '.join(INTEGRATORS)}, got {integrator!r}")
    qs, rs, ps = section("process_noise"), section("measurement_noise"), section("initial_sigma")
    return UkfTuning(
        alpha=alpha, beta=num(u, "beta", "ukf", positive=False), kappa=kappa,
        integrator=integrator,
        q=tuple(num(qs, k, "ukf.process_noise") for k in Q_KEYS),
        r_sigma=tuple(num(rs, k, "ukf.measurement_noise") for k in R_KEYS),
        p0_sigma=tuple(num(ps, k, "ukf.initial_sigma") for k in P0_KEYS),
        max_rate=num(u, "max_rate_rad_per_s", "ukf"),
    )
