"""What a sensor set can tell: the empirical observability Gramian of the observer's model over a
window of a trajectory, and the Cramer-Rao bound it implies.

Over a window of T samples the outputs y_k = h(x_k) of the measured channels (divided by their
noise sigma) depend on the parameters theta: the window's initial state x0 (4) and, when they
are unknown, the biases of the four pressure inputs, the payload at the tip and the two gyro
biases. S = dy / dtheta (central differences of whole simulated windows; the gyro biases enter
y directly) gives the Fisher information W = S^T S of the window, and with the parameters'
prior spread D = diag(1 / prior^2), the bound C = (W + D)^-1 on the covariance of any unbiased
estimate: sqrt(diag(C)) is what no observer can beat from that window (Bayesian Cramer-Rao).

A parameter the window cannot see keeps its prior (posterior / prior near 1): augmenting the
filter with it gains nothing. ``analyse`` says, per sensor set, which it can see.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from appliance.core.channels import MEASUREMENT_CHANNELS
from appliance.core.jit import standalone_kernel
from observers.kernels.ukf_sigma import worn
from observers.model import layout as L
from observers.model.dynamics import CRANE, friction_nominal, observe, propagate
from observers.model.geometry import lift_length_cs, tilt_length_cs
from observers.model.params import CraneParams

STATES = ("theta1", "omega1", "theta2", "omega2")
#: the unknowns beyond the state, their perturbation for the differences and prior sigma (SI)
EXTRA = {
    "bias_p1a": (1e3, 0.5e5), "bias_p1b": (1e3, 0.5e5), "bias_p2a": (1e3, 0.5e5),
    "bias_p2b": (1e3, 0.5e5),          # pressure-sensor biases: 0.5 bar (crane-model 4.6)
    "force_1": (10.0, 600.0), "force_2": (10.0, 600.0),  # a lumped force on each cylinder
    # (N): what pressure biases (0.5 bar on 7.85e-3 m^2 is 390 N) and worn seals add up to
    "payload_kg": (1.0, 200.0),        # an unknown log: up to a few hundred kg
    "bias_gyro1": (1e-4, 3.5e-3), "bias_gyro2": (1e-4, 3.5e-3),  # 0.2 deg/s
    "wear_1": (1e-2, 2.0), "wear_2": (1e-2, 2.0),  # a cylinder's friction x (1 + wear)
}
#: the unknowns ``analyse`` tries by default: the separate pressure biases act on a cylinder
#: only through their sum as a force, so they are tried lumped (force_1, force_2)
DEFAULT_EXTRA = ("force_1", "force_2", "payload_kg", "bias_gyro1", "bias_gyro2", "wear_1",
                 "wear_2")
#: perturbation and prior of the initial state (rad, rad/s): the prior is loose on purpose
STATE_STEP = (1e-5, 1e-5, 1e-5, 1e-5)
STATE_PRIOR = (1.0, 1.0, 1.0, 1.0)
#: a parameter is observable when the window shrinks its sigma below this share of its prior
SEEN = 0.5


@standalone_kernel
def window_outputs(model, x0, u, dt, p, method, channels, out):
    """out[k, a] = channel channels[a] of h(x_k) along x_{k+1} = f(x_k, u_k, dt), x_0 = x0."""
    x_0, x_1, x_2, x_3 = x0[0], x0[1], x0[2], x0[3]
    for k in range(out.shape[0]):
        for a in range(channels.shape[0]):
            out[k, a] = observe(model, x_0, x_1, x_2, x_3, channels[a], p)
        if k + 1 < out.shape[0]:
            x_0, x_1, x_2, x_3 = propagate(model, x_0, x_1, x_2, x_3, u[k], dt, p, method)


@dataclass
class Bound:
    """The bound of one window: the names of its parameters, the information W and the bound
    C; ``sigma`` its square roots of the diagonal, ``ratio`` sigma over the prior."""

    names: tuple[str, ...]
    information: np.ndarray
    bound: np.ndarray
    prior: np.ndarray

    @property
    def sigma(self) -> dict[str, float]:
        return dict(zip(self.names, np.sqrt(np.diag(self.bound)).tolist(), strict=True))

    @property
    def ratio(self) -> dict[str, float]:
        s = np.sqrt(np.diag(self.bound)) / self.prior
        return dict(zip(self.names, s.tolist(), strict=True))

    def rank(self, tol: float = 1e-9) -> int:
        """The numerical rank of the information (singular values above tol x the largest)."""
        sv = np.linalg.svd(self.information, compute_uv=False)
        return int(np.sum(sv > tol * sv[0])) if sv[0] > 0 else 0


def window_bound(x0: np.ndarray, u: np.ndarray, dt: float, p: np.ndarray,
                 mask: np.ndarray, noise: np.ndarray, extra: tuple[str, ...] = (),
                 model: int = CRANE, method: int = 0,
                 payload_p: tuple[np.ndarray, np.ndarray] | None = None,
                 wear_force: np.ndarray | None = None) -> Bound:
    """The Cramer-Rao bound of one window: initial state x0 (4,), inputs u (T, 4) held over
    each step, measured channels ``mask`` (4,) with noise sigma ``noise`` (4,), and the unknowns
    ``extra`` (names of EXTRA). ``payload_p``: the parameter vectors with the payload moved
    by -/+ its step (needed when "payload_kg" is unknown); ``wear_force`` (T, 2): the friction
    a unit of each cylinder's wear adds along the window (wear_friction; needed for "wear_")."""
    chans = np.flatnonzero(mask).astype(np.int64)
    area_a = p[L.AREA_A] if model == CRANE else 1.0
    if chans.size == 0:
        raise ValueError("no measured channel: nothing to observe")
    T = u.shape[0]
    scale = np.asarray(noise, np.float64)[chans]

    def outputs(x, uu, pp):
        out = np.empty((T, chans.size))
        window_outputs(model, np.asarray(x, np.float64), np.ascontiguousarray(uu), dt, pp,
                       method, chans, out)
        return (out / scale).ravel()

    columns, names, prior = [], [], []
    for i in range(4):
        d = np.zeros(4)
        d[i] = STATE_STEP[i]
        columns.append((outputs(x0 + d, u, p) - outputs(x0 - d, u, p)) / (2 * STATE_STEP[i]))
        names.append(STATES[i])
        prior.append(STATE_PRIOR[i])
    for name in extra:
        step, sd = EXTRA[name]
        if name.startswith("bias_p"):
            j = ("bias_p1a", "bias_p1b", "bias_p2a", "bias_p2b").index(name)
            up, dn = u.copy(), u.copy()
            up[:, j] += step
            dn[:, j] -= step
            col = (outputs(x0, up, p) - outputs(x0, dn, p)) / (2 * step)
        elif name.startswith("force_"):  # as a pressure on the piston side: F / A_A
            j = 0 if name == "force_1" else 2
            up, dn = u.copy(), u.copy()
            up[:, j] += step / area_a
            dn[:, j] -= step / area_a
            col = (outputs(x0, up, p) - outputs(x0, dn, p)) / (2 * step)
        elif name.startswith("wear_"):  # its friction along the window, as a pressure
            if wear_force is None:
                raise ValueError(f"{name} needs the window's friction per unit of wear")
            j = 0 if name == "wear_1" else 1
            up, dn = u.copy(), u.copy()
            up[:, 2 * j] -= step * wear_force[:, j] / area_a
            dn[:, 2 * j] += step * wear_force[:, j] / area_a
            col = (outputs(x0, up, p) - outputs(x0, dn, p)) / (2 * step)
        elif name == "payload_kg":
            if payload_p is None:
                raise ValueError("payload_kg needs the payload's parameter vectors")
            col = (outputs(x0, u, payload_p[1]) - outputs(x0, u, payload_p[0])) / (2 * step)
        else:  # a gyro bias adds to its own channel, one for one
            c = MEASUREMENT_CHANNELS.index(name.removeprefix("bias_"))
            col = np.zeros((T, chans.size))
            if c in chans:
                col[:, int(np.flatnonzero(chans == c)[0])] = 1.0 / scale[chans == c][0]
            col = col.ravel()
        columns.append(col)
        names.append(name)
        prior.append(sd)
    S = np.column_stack(columns)
    W = S.T @ S
    prior_arr = np.array(prior)
    C = np.linalg.inv(W + np.diag(1.0 / prior_arr**2))
    return Bound(tuple(names), W, C, prior_arr)


def wear_friction(x: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(T, 2): the friction (N) one unit of each cylinder's wear adds at the states x (T, 4),
    as the UKF models it (kernels.ukf_sigma.worn): the nominal friction's sliding share. Along
    a twin run's truth it stands for the filter's trajectory to first order in the wear."""
    out = np.empty((x.shape[0], 2))
    for k in range(x.shape[0]):
        j1 = lift_length_cs(np.cos(x[k, 0]), np.sin(x[k, 0]), p)[1]
        j2 = tilt_length_cs(np.cos(x[k, 2]), np.sin(x[k, 2]), p)[1]
        for c, v in enumerate((j1 * x[k, 1], j2 * x[k, 3])):
            f = friction_nominal(v, p)
            out[k, c] = worn(f, 1.0, v, p) - f
    return out


def payload_vectors(params: CraneParams, kg: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The parameter vectors with the payload at kg -/+ its perturbation (kept >= 0)."""
    step = EXTRA["payload_kg"][0]
    lo = max(kg - step, 0.0)
    return params.with_payload(lo).vector(), params.with_payload(lo + 2 * step).vector()


def analyse(truth: np.ndarray, sensors: np.ndarray, params: CraneParams, mask: np.ndarray,
            window_s: float = 2.0, every_s: float = 2.0,
            extra: tuple[str, ...] = DEFAULT_EXTRA) -> dict:
    """Windows along a twin run (truth rows for the states, the recorded pressures as inputs):
    per window the bound with the state alone unknown and with ``extra`` unknown too;
    returns the medians over the windows of each sigma and ratio."""
    p = params.vector()
    pp = payload_vectors(params)
    noise = np.array([params["sensors.position_noise"], params["sensors.position_noise"],
                      params["sensors.gyro_noise"], params["sensors.gyro_noise"]])
    t = (truth["t_ns"] - truth["t_ns"][0]) * 1e-9
    dt = float(np.median(np.diff(t)))
    n = int(round(window_s / dt))
    x = np.column_stack([truth[s] for s in STATES])
    u = np.column_stack([sensors[c] for c in ("p1a", "p1b", "p2a", "p2b")]).astype(np.float64)
    alone, full = [], []
    for k0 in range(0, len(t) - n, max(int(round(every_s / dt)), 1)):
        uu = u[k0:k0 + n]
        if not np.all(np.isfinite(uu)):
            continue
        alone.append(window_bound(x[k0], uu, dt, p, mask, noise).sigma)
        full.append(window_bound(x[k0], uu, dt, p, mask, noise, extra, payload_p=pp,
                                 wear_force=wear_friction(x[k0:k0 + n], p)))
    if not full:
        raise ValueError("the run is shorter than one window")
    return {
        "windows": len(full), "window_s": window_s,
        "state_alone": {s: float(np.median([a[s] for a in alone])) for s in STATES},
        "with_unknowns": {s: float(np.median([b.sigma[s] for b in full]))
                          for s in (*STATES, *extra)},
        "seen": {e: float(np.median([b.ratio[e] for b in full])) < SEEN for e in extra},
        "ratio": {e: float(np.median([b.ratio[e] for b in full])) for e in extra},
    }
