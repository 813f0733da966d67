"""The digital twin's plant: the 8-state valve-driven hydraulic crane (+2 spool-lag states).

Richer than the observer's model on purpose: chamber pressures from the orifice law and the
effective bulk modulus, Stribeck friction, end stops, an optional payload (in ``p``).
The twin shares the crane's geometry and rigid-body kernels with the observer model: those are
physical facts of the machine, and two copies would drift apart.

Symbols: q = [theta1, theta2, omega1, omega2, pA1, pB1, pA2, pB2, u1, u2], x_p stroke position
(m), V chamber volume (m^3), Be effective bulk modulus (Pa), K valve coefficient (m^3/(s sqrt Pa)).
"""

import math

import numpy as np

from appliance.core.jit import kernel
from observers.model import layout as L
from observers.model.dynamics import joint_accelerations
from observers.model.geometry import lift_length, tilt_length


@kernel
def stribeck_friction(v, p):
    """Friction force (N) at rod speed v (m/s): tanh Coulomb + Stribeck hump + viscous."""
    r = abs(v) / p[L.VS]
    d = r * r / 4.0 + 0.75
    mag = p[L.FC] * math.tanh(4.0 * r) + (p[L.FS] - p[L.FC]) * r / (d * d)
    return math.copysign(mag, v) + p[L.SIGMA2] * v


@kernel
def end_stop_force(xp, v, stroke, p):
    """Penalty force (N, + extends) of the cylinder's end stops; zero inside the stroke."""
    if xp < 0.0:
        return max(0.0, -p[L.STOP_K] * xp - p[L.STOP_C] * v)
    if xp > stroke:
        return min(0.0, -p[L.STOP_K] * (xp - stroke) - p[L.STOP_C] * v)
    return 0.0


@kernel
def orifice(dp, p):
    """Signed square-root law, laminar (linear) below the transition pressure drop."""
    tr = p[L.DP_TR]
    if abs(dp) >= tr:
        return math.copysign(math.sqrt(abs(dp)), dp)
    return dp / math.sqrt(tr)


@kernel
def chamber_rates(pa, pb, u, xp, sdot, stroke, vh, kv, p):
    """dpA/dt, dpB/dt (Pa/s) of one cylinder: valve flows, piston motion, leakage."""
    ps, pt = p[L.PS], p[L.PT]
    if u >= 0.0:
        qa = kv * u * orifice(ps - pa, p)
        qb = -kv * u * orifice(pb - pt, p)
    else:
        qa = kv * u * orifice(pa - pt, p)
        qb = -kv * u * orifice(ps - pb, p)
    ql = p[L.LEAK] * (pa - pb)
    va = max(vh + p[L.AREA_A] * xp, 0.1 * vh)
    vb = max(vh + p[L.AREA_B] * (stroke - xp), 0.1 * vh)
    bea = 1.0 / (1.0 / p[L.B_OIL] + (vh / va) / p[L.B_HOSE])
    beb = 1.0 / (1.0 / p[L.B_OIL] + (vh / vb) / p[L.B_HOSE])
    return (bea / va * (qa - p[L.AREA_A] * sdot - ql), beb / vb * (qb + p[L.AREA_B] * sdot + ql))


@kernel
def plant_deriv(q, cmd1, cmd2, p, wear, out):
    """Time derivative of the plant state q (10,) under spool commands cmd1, cmd2 in [-1, 1];
    wear (2,) scales each cylinder's friction (1: as new)."""
    th1, th2, om1, om2 = q[0], q[1], q[2], q[3]
    s1, j1 = lift_length(th1, p)
    s2, j2 = tilt_length(th2, p)
    v1, v2 = j1 * om1, j2 * om2
    x1, x2 = s1 - p[L.L1MIN], s2 - p[L.L2MIN]
    aa, ab = p[L.AREA_A], p[L.AREA_B]
    f1 = (q[4] * aa - q[5] * ab - wear[0] * stribeck_friction(v1, p)
          + end_stop_force(x1, v1, p[L.H1], p))
    f2 = (q[6] * aa - q[7] * ab - wear[1] * stribeck_friction(v2, p)
          + end_stop_force(x2, v2, p[L.H2], p))
    a1, a2 = joint_accelerations(th1, th2, om1, om2, j1 * f1, j2 * f2, p)
    out[0], out[1], out[2], out[3] = om1, om2, a1, a2
    out[4], out[5] = chamber_rates(q[4], q[5], q[8], x1, v1, p[L.H1], p[L.VH1], p[L.KV1], p)
    out[6], out[7] = chamber_rates(q[6], q[7], q[9], x2, v2, p[L.H2], p[L.VH2], p[L.KV2], p)
    tau = p[L.TAU_V]
    if tau > 0.0:
        out[8], out[9] = (cmd1 - q[8]) / tau, (cmd2 - q[9]) / tau
    else:
        out[8], out[9] = 0.0, 0.0


@kernel
def plant_step(q, cmd1, cmd2, dt, nsub, p, wear, work):
    """Advance q in place by dt (s) with nsub RK4 substeps; work is caller-owned, shape (5, 10).

    Without spool lag (TAU_V = 0) the spools follow the commands at once. Chamber pressures are
    floored at P_MIN after each substep (numerical cavitation floor).
    """
    if p[L.TAU_V] <= 0.0:
        q[8], q[9] = cmd1, cmd2
    h = dt / nsub
    k1, k2, k3, k4, y = work[0], work[1], work[2], work[3], work[4]
    n = q.shape[0]
    for _ in range(nsub):
        plant_deriv(q, cmd1, cmd2, p, wear, k1)
        for i in range(n):
            y[i] = q[i] + 0.5 * h * k1[i]
        plant_deriv(y, cmd1, cmd2, p, wear, k2)
        for i in range(n):
            y[i] = q[i] + 0.5 * h * k2[i]
        plant_deriv(y, cmd1, cmd2, p, wear, k3)
        for i in range(n):
            y[i] = q[i] + h * k3[i]
        plant_deriv(y, cmd1, cmd2, p, wear, k4)
        for i in range(n):
            q[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        for i in range(4, 8):
            q[i] = max(q[i], p[L.P_MIN])


@kernel
def plant_run(q0, cmds, dt, nsub, p, wear, out):
    """Whole run in one loop: out[k] is the state at sample k; cmds[k] is held over [k, k+1)."""
    q = q0.copy()
    work = np.empty((5, q.shape[0]))
    n = out.shape[0]
    for k in range(n):
        out[k, :] = q
        if k + 1 < n:
            plant_step(q, cmds[k, 0], cmds[k, 1], dt, nsub, p, wear, work)


@kernel
def cylinder_lengths(theta1, theta2, p, s1, s2):
    """True cylinder lengths (m) for arrays of joint angles, written into s1 and s2."""
    for k in range(theta1.shape[0]):
        s1[k] = lift_length(theta1[k], p)[0]
        s2[k] = tilt_length(theta2[k], p)[0]
