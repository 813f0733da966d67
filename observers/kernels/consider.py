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

#: the angle step (rad) of the torque balance's central difference, and its cos and sin
BALANCE_STEP = 1e-3
COS_STEP, SIN_STEP = math.cos(BALANCE_STEP), math.sin(BALANCE_STEP)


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
