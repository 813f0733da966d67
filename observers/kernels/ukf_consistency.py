"""What keeps the UKF's covariance honest: each variance capped at its joint's range, an
angle's variance kept where an end stop clamps its points, the consistency monitor that widens
the covariance when the model no longer explains the data, and the consider term the model's
own torque error adds to the reported variance of an angle no sensor measures, and what is
left unresolved of a gyro's bias where neither angle is measured."""

import math

from appliance.core.jit import kernel
from observers.kernels.consider import balance_variance, bias_left_by_drift, raise_rates
from observers.kernels.mismatch import (
    FLAG_MISMATCH,
    MC_BIAS_SD,
    MC_FLOOR1,
    MC_FLOOR2,
    MC_STEP_Q,
    MC_TAU1,
    MC_TAU2,
    mismatch_widening,
    step_window,
)
from observers.kernels.ukf_work import (
    A_B1,
    A_F1,
    A_F2,
    A_MP,
    AUG_UNIT,
    MPB,
    SXF,
    N,
)

#: mon (MON_SIZE,): the consistency monitor's state (kernels.mismatch: 2), then per gyro bias
#: the seconds it has been learnt with neither angle measured, the integral of its angle's
#: reported variance over them (rad^2 s), and the last raise of its reported variance; then the
#: payload-step detector's short window of the NIS per channel and whether it is raised
MON_UT, MON_UI, MON_LIFT, MON_STEP, MON_SIZE = 2, 4, 6, 8, 10


@kernel
def limit_covariance(P, b):
    """Cap each crane state's variance at its range's (uniform spread), scaling rows and
    columns (the augmented unknowns' rows and columns scale with the crane's)."""
    c0 = (b[1] - b[0]) ** 2 / 12.0
    c2 = (b[3] - b[2]) ** 2 / 12.0
    c1 = b[4] * b[4] / 3.0
    s0 = math.sqrt(c0 / P[0, 0]) if P[0, 0] > c0 else 1.0
    s1 = math.sqrt(c1 / P[1, 1]) if P[1, 1] > c1 else 1.0
    s2 = math.sqrt(c2 / P[2, 2]) if P[2, 2] > c2 else 1.0
    s3 = math.sqrt(c1 / P[3, 3]) if P[3, 3] > c1 else 1.0
    if s0 == 1.0 and s1 == 1.0 and s2 == 1.0 and s3 == 1.0:
        return
    sc = (s0, s1, s2, s3)
    n = P.shape[0]
    for i in range(n):
        si = sc[i] if i < N else 1.0
        for j in range(n):
            P[i, j] *= si * (sc[j] if j < N else 1.0)


@kernel
def keep_spread_at_stop(P, sig, nsig, i, lo, hi, mats):
    """Where an end stop clamped some of angle i's propagated points, keep its variance at
    least the step's prior one (in mats[MPB]), scaling row and column i: the stop clamps the
    points, not what the filter knows, and an estimate held at a stop would otherwise grow
    certain of a wrong angle there and stop listening to its measurements."""
    clamped = False
    for s in range(nsig):
        v = sig[SXF, s, i]
        if v == lo or v == hi:
            clamped = True
            break
    if not clamped or not P[i, i] < mats[MPB, i, i]:
        return
    if P[i, i] <= 0.0:  # all clamped onto one value: only the prior's variance is left
        for j in range(P.shape[0]):
            P[i, j] = 0.0
            P[j, i] = 0.0
        P[i, i] = mats[MPB, i, i]
        return
    r = math.sqrt(mats[MPB, i, i] / P[i, i])
    for j in range(P.shape[0]):
        P[i, j] *= r
        P[j, i] *= r


@kernel
def monitor(mon, mcfg, nis, mask, dt, P):
    """The consistency monitor (kernels.mismatch) after a step of dt (s): while the model no
    longer explains the data the covariance is widened by the window's excess, at most a
    factor mcfg[MC_WIDEN] per step, so that the reported sigma grows to what the innovations
    show instead of staying falsely small. Returns FLAG_MISMATCH while raised, else 0."""
    f = mismatch_widening(mon, mcfg, nis, mask, dt)
    if f == 0.0:
        return 0
    if f > 1.0:  # P <- D P D, D = sqrt(f) on the crane's states (1 on the augmented ones,
        # which the data may not pin: widened they would grow without end); stays SPD
        r = math.sqrt(f)
        n = P.shape[0]
        for i in range(n):
            for j in range(n):
                P[i, j] *= (r if i < N else 1.0) * (r if j < N else 1.0)
    return FLAG_MISMATCH


@kernel
def follow_payload_step(mon, mcfg, nis, mask, dt, P, aug):
    """The payload-step detector (kernels.mismatch.step_window on mon[MON_STEP:]) after a
    step of dt (s) with NIS nis over the channels in mask: while it is raised the payload
    walks at mcfg[MC_STEP_Q] per second (its variance grows by that times dt a step). A log
    gripped or let go is a step the payload's slow walk follows only in part within its
    first tenths of a second: the rest of the torque went into the lumped forces and the
    wear, which walk slower still and kept it (on a worn crane 1 kN on the lift's force, 10
    kg on the payload when the boom next moved). Raised, the payload takes the innovations;
    as it explains them the window falls and the walk ends. A growing payload variance is
    all it adds: P stays SPD."""
    j = aug[A_MP]
    if j < 0 or mcfg[MC_STEP_Q] <= 0.0:
        return
    if step_window(mon, MON_STEP, mcfg, nis, mask, dt):
        P[j, j] += mcfg[MC_STEP_Q] * dt


@kernel
def _unknown(x, aug, a):
    """Augmented unknown a of the estimate x in SI; 0 where not estimated."""
    return x[aug[a]] * AUG_UNIT[a] if aug[a] >= 0 else 0.0


@kernel
def consider_variance(c1, s1, c2, s2, x, u, p, aug, mcfg, b):
    """The consider term (kernels.consider.balance_variance) of the torque errors
    mcfg[MC_TAU1], mcfg[MC_TAU2] (0 where the angle is measured) at the estimate x (c1, s1,
    c2, s2: the cos and sin of its angles) and inputs u. The estimate's own covariance does
    not hold it: widened, it would let the filter move the angle, not the lumped force, to
    explain every torque mismatch, and lose it."""
    return balance_variance(c1, s1, c2, s2, _unknown(x, aug, A_F1), _unknown(x, aug, A_F2),
                            _unknown(x, aug, A_MP), u, p, mcfg[MC_TAU1], mcfg[MC_TAU2], b)


@kernel
def report_unresolved_biases(mon, P, aug, mcfg, v1, v2, dt, rep):
    """With neither angle measured (the angles' floor set), the reported rates rep (4, 4)
    and gyro biases (mon[MON_LIFT:]) take what the angles' drift leaves unresolved of each
    bias (v1, v2: the variances added to theta1's and theta2's report this step; gyro 1
    integrates theta1, gyro 2 theta1 + theta2), as the particle filter's
    (kernels.pf_unknowns.report_unresolved_biases; kernels.consider.bias_left_by_drift),
    where the filter's own variance is less. The UKF's is
    conditional on a pose only the pressures tell, to 0.3 rad: learnt against a wrong one,
    its biases were 2 to 13 mrad/s off against a sigma of 1 (the suite with the gyros
    alone). Where one angle is measured the UKF learns the bias against that joint's
    balance too (gyro1,s2: omega1 1.3 mrad/s on the suite), and nothing is added: raised
    there as here, the suite's NEES coverage with gyro1,s2 went from 0.86 to 0.74 (below the
    band 0.13 to 0.25 of the steps; s2,gyro1,gyro2 0.90 to 0.66), though omega1's sigma is
    too small on some cranes (36 other ones, seeds 201 to 203: a run's mean z^2 1.5 at the
    median)."""
    mon[MON_LIFT] = mon[MON_LIFT + 1] = 0.0
    if mcfg[MC_FLOOR1] <= 0.0 or mcfg[MC_BIAS_SD] <= 0.0:
        return
    for j in range(2):
        i, v = aug[A_B1 + j], v1 if j == 0 else v1 + v2
        if i < 0 or v <= 0.0:
            continue
        mon[MON_UT + j] += dt
        mon[MON_UI + j] += v * dt
        u = bias_left_by_drift(mon[MON_UT + j], mon[MON_UI + j], mcfg[MC_BIAS_SD])
        have = P[i, i] * AUG_UNIT[A_B1 + j] ** 2
        mon[MON_LIFT + j] = u - have if have < u else 0.0
    raise_rates(rep, mon[MON_LIFT], mon[MON_LIFT + 1], aug[A_B1 + 1] >= 0)


@kernel
def report_doubt(c1, s1, c2, s2, x, P, u, p, aug, mcfg, b, mon, dt, rep):
    """What the reported crane covariance rep (4, 4) adds to the filter's at the estimate x
    (c1, s1, c2, s2: the cos and sin of its angles): the consider term of each unmeasured
    angle, never below the angles' floor, then the unresolved gyro biases."""
    v1, v2 = consider_variance(c1, s1, c2, s2, x, u, p, aug, mcfg, b)
    p1, p2 = rep[0, 0], rep[2, 2]
    rep[0, 0] = max(p1 + v1, mcfg[MC_FLOOR1])
    rep[2, 2] = max(p2 + v2, mcfg[MC_FLOOR2])
    report_unresolved_biases(mon, P, aug, mcfg, rep[0, 0] - p1, rep[2, 2] - p2, dt, rep)
