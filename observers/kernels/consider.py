"""The consider term both filters add to the variance they report for an angle no sensor
measures (crane-model.md, section 9).

Without a cylinder sensor on a joint, a filter knows that joint's angle only from the torque
balance r(theta) = J(theta) F - G(theta) (dynamics.static_residual_cs): a torque error dtau the
model cannot see (a mass, a seal's friction off the nominal) moves the angle that balances by
dtau / |dr/dtheta|. No data shows that error, so no filter can learn it: the estimate's own
covariance (or particle cloud) does not hold it, the covariance reported adds it.
"""

import math

from appliance.core.jit import kernel
from observers.model.dynamics import static_residual_cs
from observers.model.geometry import lift_length_cs, tilt_length_cs

#: the angle step (rad) of the torque balance's central difference, and its cos and sin
BALANCE_STEP = 1e-3
COS_STEP, SIN_STEP = math.cos(BALANCE_STEP), math.sin(BALANCE_STEP)


@kernel
def bias_left_by_drift(t, vdt, prior):
    """The variance of a gyro bias whose angle no sensor measures, after t seconds (both
    filters' report of an unresolved bias): the bias shows only through the angle's drift
    against the torque balance, whose error is a constant of the run, so two looks t apart
    tell it to sqrt(2 v) / t, v the balance's variance (its mean over the t seconds: vdt /
    t, vdt its integral); with its prior sigma, 1 / (1 / prior^2 + t^2 / (2 v))."""
    return 1.0 / (1.0 / (prior * prior) + t * t * t / (2.0 * vdt))


@kernel
def raise_rates(rep, l1, l2, gyro2):
    """The reported crane covariance rep (4, 4) with gyro bias 1's variance raised by l1 and
    bias 2's by l2: omega1 = gyro1 - b1, and, where gyro 2 is read (gyro2), omega2 = gyro2 -
    b2 - omega1, so b1 moves omega2 the other way."""
    rep[1, 1] += l1
    if gyro2:
        rep[3, 3] += l2 + l1
        rep[1, 3] -= l1
        rep[3, 1] -= l1


@kernel
def balance_variance(c1, s1, c2, s2, d1, d2, mp, u, p, t1, t2, b):
    """(var theta1, var theta2) that the torque errors t1, t2 (N m; 0 where the angle is
    measured) leave in the angles balancing the torques at an estimate whose angles have
    cos and sin (c1, s1), (c2, s2), with lumped forces d1, d2 (N), payload mp (kg) and inputs
    u; each at most its range's uniform spread (b: the joint bounds). The slope is a central
    difference of +-BALANCE_STEP, the angles turned by the angle-sum formulas."""
    v1, v2 = 0.0, 0.0
    if t1 == 0.0 and t2 == 0.0:
        return v1, v2
    mp = max(mp, 0.0)
    w = 2.0 * BALANCE_STEP
    if t1 > 0.0:
        dr = balance_change(0, c1, s1, c2, s2, d1, d2, mp, u, p)
        v1 = min((t1 * w / max(abs(dr), w)) ** 2, (b[1] - b[0]) ** 2 / 12.0)
    if t2 > 0.0:
        dr = balance_change(1, c1, s1, c2, s2, d1, d2, mp, u, p)
        v2 = min((t2 * w / max(abs(dr), w)) ** 2, (b[3] - b[2]) ** 2 / 12.0)
    return v1, v2


@kernel
def balance_change(j, c1, s1, c2, s2, d1, d2, mp, u, p):
    """r_j(theta_j + BALANCE_STEP) - r_j(theta_j - BALANCE_STEP): joint j's torque balance
    across the central difference in its own angle (N m)."""
    ch, sh = COS_STEP, SIN_STEP
    dr = 0.0
    for sign in (1.0, -1.0):
        if j == 0:
            c, s = c1 * ch - sign * s1 * sh, s1 * ch + sign * c1 * sh
            r = static_residual_cs(c, s, c2, s2, u, p, d1, d2, mp)[0]
        else:
            c, s = c2 * ch - sign * s2 * sh, s2 * ch + sign * c2 * sh
            r = static_residual_cs(c1, s1, c, s, u, p, d1, d2, mp)[1]
        dr += sign * r
    return dr


#: pose_posterior's output: the angles' means, variances and covariance, the payload's mean
#: and sigma, and the smallest normalised squared balance residual over the grid
PP_TH1, PP_TH2, PP_V1, PP_V2, PP_C12, PP_MP, PP_SDMP, PP_QMIN = range(8)


@kernel
def pose_posterior(u, p, t1, t2, force_sd, g1, g2, gm, mp_sd, out):
    """What the pressures alone say of the pose, at rest: over the grid g1 x g2 (rad) of the
    angles and gm (kg) of the payload, each point weighted by the likelihood of its two
    torque balances, exp(-q / 2), q = sum_j (r_j / T_j)^2 with T_j^2 = t_j^2 + (J_j
    force_sd)^2 (the model's torque error and a lumped force of the prior's sigma on the
    cylinder's moment arm), and the payload's prior N(0, mp_sd^2). Writes out[PP_*]: the
    moments of that posterior. The balances are linear in the payload, so each pose costs
    two evaluations whatever gm holds."""
    n1, n2, nm = g1.shape[0], g2.shape[0], gm.shape[0]
    qmin = math.inf
    for pass_ in range(2):
        sw = s1 = s2 = s11 = s22 = s12 = sm = smm = 0.0
        for i in range(n1):
            c1, sn1 = math.cos(g1[i]), math.sin(g1[i])
            j1 = lift_length_cs(c1, sn1, p)[1]
            w1 = t1 * t1 + (j1 * force_sd) ** 2
            for k in range(n2):
                c2, sn2 = math.cos(g2[k]), math.sin(g2[k])
                j2 = tilt_length_cs(c2, sn2, p)[1]
                w2 = t2 * t2 + (j2 * force_sd) ** 2
                a1, a2 = static_residual_cs(c1, sn1, c2, sn2, u, p, 0.0, 0.0, 0.0)
                b1, b2 = static_residual_cs(c1, sn1, c2, sn2, u, p, 0.0, 0.0, 1.0)
                for m in range(nm):
                    r1 = a1 + gm[m] * (b1 - a1)
                    r2 = a2 + gm[m] * (b2 - a2)
                    q = r1 * r1 / w1 + r2 * r2 / w2 + (gm[m] / mp_sd) ** 2
                    if pass_ == 0:
                        qmin = min(qmin, q)
                        continue
                    w = math.exp(-0.5 * (q - qmin))
                    sw += w
                    s1 += w * g1[i]
                    s2 += w * g2[k]
                    s11 += w * g1[i] * g1[i]
                    s22 += w * g2[k] * g2[k]
                    s12 += w * g1[i] * g2[k]
                    sm += w * gm[m]
                    smm += w * gm[m] * gm[m]
    m1, m2, mm = s1 / sw, s2 / sw, sm / sw
    out[PP_TH1], out[PP_TH2] = m1, m2
    out[PP_V1] = max(s11 / sw - m1 * m1, 0.0)
    out[PP_V2] = max(s22 / sw - m2 * m2, 0.0)
    out[PP_C12] = s12 / sw - m1 * m2
    out[PP_MP], out[PP_SDMP] = mm, math.sqrt(max(smm / sw - mm * mm, 0.0))
    out[PP_QMIN] = qmin
