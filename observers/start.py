"""The first estimate and the joint bounds: what the UKF and the particle filter start from.

The first sample gives the angles from the cylinder lengths where they are measured, else from
the static torque balance of the measured pressures, and the rates from the gyros. The joint
bounds are the cylinders' stroke ends (end stops both filters apply), with a slack.

A crane may start holding a log. Where one joint's angle is measured and the other's is not,
the two joints' balances then give both the other angle and the payload: each joint's torque
is linear in the payload, so the measured joint's balance gives the payload at every angle of
the other, and the other's balance picks the angle (``joint_balance``). Started from an empty
hook instead, a 250 kg log puts the boom's angle 0.5 rad off, beyond what the filter finds its
way back from.

Where neither angle is measured (the gyros alone), two balances cannot fix two angles and a
payload: many poses hold the same pressures within the model's torque errors and a seal's
friction, some 0.5 rad apart. The start then takes the mean and covariance of the poses the
pressures allow (``pose_from_pressures``, a posterior over a grid of angles and payloads),
and the filters never report an angle's variance below that spread: the gyros measure rates,
and nothing later tells those poses apart.
"""

from __future__ import annotations

import math

import numpy as np

from observers.kernels.consider import (
    PP_C12,
    PP_MP,
    PP_QMIN,
    PP_SDMP,
    PP_TH1,
    PP_TH2,
    PP_V1,
    PP_V2,
    pose_posterior,
)
from observers.kernels.mismatch import MC_FLOOR1, MC_FLOOR2, MC_TAU1, MC_TAU2
from observers.model import layout as L
from observers.model.dynamics import static_residual, static_residual_cs
from observers.model.geometry import lift_angle, lift_length, tilt_angle, tilt_length

# operating ranges searched when an angle must come from the static torque balance
THETA1_RANGE = (math.radians(-24.0), math.radians(91.0))
THETA2_RANGE = (math.radians(-170.0), math.radians(-2.0))
# the payloads a start may find (kg): an empty hook's balance may give a little below zero
PAYLOAD_RANGE = (-100.0, 1000.0)


#: how far past a stroke's nominal end (m) a cylinder's reading may go, for both filters' end
#: stops: an end stop gives under load (the twin's, 1e7 N/m, let a lowered boom with a 400 kg
#: log on it and the lift cylinder still retracting 17 mm past its end), and a real cylinder's
#: reading passes it by the mounting's play and the sensor's zero. A filter stopped at the
#: nominal end cannot follow such a reading: its error there was 0.08 rad with a sigma of 2e-6
#: (UKF), the particle filter's weights collapsed on every step.
STROKE_SLACK_M = 0.025


def joint_bounds(p: np.ndarray, tuning, mask: np.ndarray | None = None,
                 slack: float = STROKE_SLACK_M) -> np.ndarray:
    """[theta1 lo, hi, theta2 lo, hi, largest |omega|, the four nominal ends, then the UKF's
    end stops while its estimate is on a stop (ukf_work.on_stop_bounds: the slack also where
    only the joint's gyro is measured)]: the end stops both filters clamp to, the lift
    stroke's ends and the tilt stroke's retracted end each ``slack`` past its nominal end
    where the sensor set ``mask`` measures that cylinder's
    position (None: both, as the CUDA library's filter is made; without the reading nothing
    tells a filter that the crane passed the nominal end, and the slack only gave a cloud on
    a wrong pose more room), and the jib touching the boom (THETA2_RANGE); the tuning's rate;
    the nominal ends, where a crane at its stop is held by a force the model does not have
    (dynamics.solve_held, ukf_work.at_stop)."""
    s1 = slack if mask is None or mask[L.S1] else 0.0
    s2 = slack if mask is None or mask[L.S2] else 0.0
    # on the stop (ukf_work.on_stop_bounds): the slack a gyro's reading also tells
    g1 = slack if mask is None or mask[L.S1] or mask[L.GYRO1] else 0.0
    g2 = slack if mask is None or mask[L.S2] or mask[L.GYRO2] else 0.0

    def lift_ends(s):
        a, b = lift_angle(p[L.L1MIN] - s, p), lift_angle(p[L.L1MIN] + p[L.H1] + s, p)
        return min(a, b), max(a, b)

    lo1, hi1 = lift_ends(s1)
    nlo1, nhi1 = lift_ends(0.0)
    t2_hi, nt2_hi = tilt_angle(p[L.L2MIN] - s2, p), tilt_angle(p[L.L2MIN], p)
    glo1, ghi1 = lift_ends(g1)
    return np.array([lo1, hi1, THETA2_RANGE[0], t2_hi, tuning.max_rate,
                     nlo1, nhi1, THETA2_RANGE[0], nt2_hi,
                     glo1, ghi1, THETA2_RANGE[0], tilt_angle(p[L.L2MIN] - g2, p)])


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


def _residual(j: int, t1: float, t2: float, u: np.ndarray, p: np.ndarray, mp: float) -> float:
    """Joint j's static torque balance (N m) at (t1, t2) with a payload mp (kg)."""
    return static_residual_cs(math.cos(t1), math.sin(t1), math.cos(t2), math.sin(t2), u, p,
                              0.0, 0.0, mp)[j]


def _payload_at(j: int, t1: float, t2: float, u: np.ndarray,
                p: np.ndarray) -> tuple[float, float]:
    """The payload (kg) that balances joint j at (t1, t2), and joint j's torque per kg."""
    r0 = _residual(j, t1, t2, u, p, 0.0)
    slope = _residual(j, t1, t2, u, p, 1.0) - r0
    return (-r0 / slope if slope != 0.0 else math.nan), slope


def joint_balance(known: float, u: np.ndarray, p: np.ndarray,
                  measured: int = 1) -> tuple[float, float, float]:
    """(the unmeasured angle, payload kg, torque per kg of the measured angle's joint) that
    balance both joints at rest with the measured joint's angle at ``known`` (measured 1: the
    jib's, the boom's angle found; 0: the boom's, the jib's found). The measured joint's balance
    gives the payload at every angle of the other, whose own balance picks the angle. NaNs
    where no angle in range balances with a payload in PAYLOAD_RANGE."""
    other = 1 - measured
    rng = THETA1_RANGE if other == 0 else THETA2_RANGE

    def pose(t: float) -> tuple[float, float]:
        return (t, known) if other == 0 else (known, t)

    def payload(t: float) -> float:
        return _payload_at(measured, *pose(t), u, p)[0]

    def balance(t: float) -> float:
        return _residual(other, *pose(t), u, p, payload(t))

    grid = np.linspace(*rng, 241)
    mps = np.array([payload(t) for t in grid])
    ok = np.isfinite(mps) & (mps >= PAYLOAD_RANGE[0]) & (mps <= PAYLOAD_RANGE[1])
    vals = np.array([balance(t) if k else math.nan for t, k in zip(grid, ok, strict=True)])
    roots = np.flatnonzero(ok[:-1] & ok[1:] & (np.sign(vals[:-1]) * np.sign(vals[1:]) <= 0))
    if roots.size == 0:
        return math.nan, math.nan, math.nan
    i = roots[np.argmin(np.abs(mps[roots]))]  # the lightest payload that balances
    t = _balance_root(balance, grid[i], grid[i + 1])
    mp, slope = _payload_at(measured, *pose(t), u, p)
    return t, mp, slope


#: the grid of pose_from_pressures: about 1 degree in each angle, 25 kg in the payload
POSE_GRID = (116, 169, np.arange(0.0, PAYLOAD_RANGE[1] + 1.0, 25.0))


def pose_from_pressures(u: np.ndarray, p: np.ndarray, tuning) -> np.ndarray:
    """The posterior of the pose and payload the pressures alone allow at rest
    (kernels.consider.pose_posterior: out[PP_*]), with the tuning's torque errors, force
    prior and payload prior."""
    g1 = np.linspace(*THETA1_RANGE, POSE_GRID[0])
    g2 = np.linspace(*THETA2_RANGE, POSE_GRID[1])
    out = np.empty(8)
    t1, t2 = tuning.torque_error
    pose_posterior(np.asarray(u, np.float64), p, t1, t2, tuning.aug_p0_sigma[0], g1, g2,
                   POSE_GRID[2], tuning.aug_p0_sigma[1], out)
    return out


def initial_estimate(z: np.ndarray, present: np.ndarray, u: np.ndarray, p: np.ndarray,
                     tuning, found: dict | None = None, payload: bool = False,
                     pose_start: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """x0, P0 from the first sample: angles from the cylinders where measured, else from the
    static torque balance of the measured pressures; rates from the gyros, else zero.

    payload: the filter estimates the payload. Then, where the balances of both joints give
    the unmeasured angle and the payload (one angle measured), the start takes both
    (joint_balance), and ``found`` gets "kg" and "sigma_kg", the payload's start (the
    measured joint's cylinder force prior as a torque, over that joint's torque per kg). Where
    neither angle is measured the angles' mean and covariance are those of
    pose_from_pressures, and ``found`` gets "angle_floor" (the two angles' variances), and
    with payload also the payload's "kg" and "sigma_kg". pose_start False: the angles still
    from the balance roots with the tuning's prior sigma (the particle filter's start: a
    cloud drawn over the whole spread lost the data), the floor still found."""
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
    found = {} if found is None else found
    cov12 = 0.0
    if payload and math.isfinite(th2) != math.isfinite(th1):  # one angle measured
        th1, th2 = _start_under_load(th1, th2, u, p, tuning, found)
    if not math.isfinite(th1) and not math.isfinite(th2):
        pose = _start_from_pressures(u, p, tuning, found, payload and pose_start)
        if pose is not None and pose_start:
            th1, th2 = pose[0], pose[1]
            var[L.TH1], var[L.TH2], cov12 = pose[2], pose[3], pose[4]
    # what is still unknown: each angle from its own joint's balance, from mid-range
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
    P = np.diag(var)
    P[L.TH1, L.TH2] = P[L.TH2, L.TH1] = cov12
    return x, P


def consider_for(mcfg: np.ndarray, mask: np.ndarray, tuning) -> None:
    """Both filters' consider settings for the sensor set ``mask``: the model's torque error
    on each joint whose angle is not measured (it bounds what a filter can know of that
    angle); with an angle measured, the start's pose spread no longer holds."""
    mcfg[MC_TAU1] = 0.0 if mask[L.S1] else tuning.torque_error[0]
    mcfg[MC_TAU2] = 0.0 if mask[L.S2] else tuning.torque_error[1]
    if mask[L.S1] or mask[L.S2]:
        mcfg[MC_FLOOR1] = mcfg[MC_FLOOR2] = 0.0


def floor_from_start(mcfg: np.ndarray, found: dict) -> None:
    """The reported angle variances' floor from what initial_estimate found: the pose spread
    the pressures allow, where neither angle is measured (both torque errors on), else none."""
    both = mcfg[MC_TAU1] > 0.0 and mcfg[MC_TAU2] > 0.0
    mcfg[MC_FLOOR1], mcfg[MC_FLOOR2] = found.get("angle_floor", (0.0, 0.0)) if both else (0.0, 0.0)


def _start_under_load(th1: float, th2: float, u: np.ndarray, p: np.ndarray, tuning,
                      found: dict) -> tuple[float, float]:
    """One angle measured (the other NaN): both angles, the unmeasured one from both joints'
    balances with the payload they give (joint_balance; into ``found``); as they came where
    no payload in range balances."""
    measured = 1 if math.isfinite(th2) else 0
    angle, mp, slope = joint_balance(th2 if measured else th1, u, p, measured)
    if not math.isfinite(angle):
        return th1, th2
    th1, th2 = (angle, th2) if measured else (th1, angle)
    arm = abs(tilt_length(th2, p)[1] if measured else lift_length(th1, p)[1])
    sd = arm * tuning.aug_p0_sigma[0] / abs(slope)
    found["kg"], found["sigma_kg"] = mp, min(sd, tuning.aug_p0_sigma[1])
    return th1, th2


def _start_from_pressures(u: np.ndarray, p: np.ndarray, tuning, found: dict,
                          payload: bool) -> tuple[float, float, float, float, float] | None:
    """Neither angle measured: (theta1, theta2, their variances, their covariance) of
    pose_from_pressures, each variance at least a grid cell's and the covariance kept
    positive definite; ``found`` gets "angle_floor" and, with payload, the payload's start."""
    pose = pose_from_pressures(u, p, tuning)
    if not math.isfinite(pose[PP_QMIN]):
        return None
    v1 = max(pose[PP_V1], _cell(THETA1_RANGE, POSE_GRID[0]))
    v2 = max(pose[PP_V2], _cell(THETA2_RANGE, POSE_GRID[1]))
    found["angle_floor"] = (float(v1), float(v2))
    if payload:
        found["kg"], found["sigma_kg"] = pose[PP_MP], max(pose[PP_SDMP], 25.0)
    spread = math.sqrt(pose[PP_V1] * pose[PP_V2])
    rho = min(max(pose[PP_C12] / spread, -0.99), 0.99) if spread > 0.0 else 0.0
    return pose[PP_TH1], pose[PP_TH2], v1, v2, rho * math.sqrt(v1 * v2)


def _cell(rng: tuple[float, float], n: int) -> float:
    """The variance of a uniform spread over one cell of an n-point grid over rng."""
    return ((rng[1] - rng[0]) / (n - 1)) ** 2 / 12.0
