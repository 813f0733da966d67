"""The observer's 4-state pressure-driven crane model: dynamics, discrete step, measurement.

Symbols: x = [theta1, omega1, theta2, omega2], u = [p1a, p1b, p2a, p2b] (Pa), M the 2x2 mass
matrix, c the Coriolis/centrifugal vector, G the gravity torques, tau = [J1 F1, J2 F2].
M qdd + c + G = tau. Friction is Coulomb (tanh-smoothed) + viscous with nominal coefficients:
the observer never knows the Stribeck hump, the valves or a payload (the twin has them).
"""

import math

from appliance.core.channels import DERIVED_NAMES
from appliance.core.jit import kernel, standalone_kernel
from observers.model import layout as L
from observers.model.geometry import (
    lift_length,
    lift_length_cs,
    tilt_length,
    tilt_length_cs,
    tip_position,
)

EULER, HEUN, RK4 = 0, 1, 2


@kernel
def rigid_body(theta1, theta2, omega1, omega2, p):
    """Mass matrix (M11, M12, M22), Coriolis terms (c1, c2) and gravity torques (G1, G2)."""
    return rigid_body_cs(math.cos(theta1), math.sin(theta1), math.cos(theta2), math.sin(theta2),
                         omega1, omega2, p)


@kernel
def rigid_body_cs(c1t, s1t, ct, st, omega1, omega2, p):
    """:func:`rigid_body` from the cosines and sines of theta1 and theta2."""
    return _rigid_body(c1t, s1t, ct, st, omega1, omega2, p, p[L.M2], p[L.CM2X], p[L.CM2Y],
                       p[L.I2])


@kernel
def fold_payload(p, mp):
    """The jib's mass, centre of mass (x, y) and inertia about it with a point mass mp (kg) at
    the tip point T, by the parallel-axis rule (as params.vector folds a known payload)."""
    mj, cjx, cjy, tx, ty = p[L.M2], p[L.CM2X], p[L.CM2Y], p[L.TX], p[L.TY]
    m2 = mj + mp
    cx, cy = (mj * cjx + mp * tx) / m2, (mj * cjy + mp * ty) / m2
    i2 = (p[L.I2] + mj * ((cjx - cx) ** 2 + (cjy - cy) ** 2)
          + mp * ((tx - cx) ** 2 + (ty - cy) ** 2))
    return m2, cx, cy, i2


@kernel
def rigid_body_load(c1t, s1t, ct, st, omega1, omega2, p, mp, mpi):
    """:func:`rigid_body_cs` with a point mass at the tip: mp (kg) in the gravity torques, mpi
    in the mass matrix and the Coriolis terms. The UKF gives every sigma point its own mp but
    the estimate's mpi: a payload's pull on the crane is what tells it, and a sigma point
    whose inertia changed too would scale the measured pressures' noise by its payload, and
    that noise, squared in the filter's gain, would drift the payload's estimate."""
    if mp == 0.0 and mpi == 0.0:
        return rigid_body_cs(c1t, s1t, ct, st, omega1, omega2, p)
    return _rigid_body_payload(c1t, s1t, ct, st, omega1, omega2, p, mp, mpi)


# compiled on its own, not inlined: inlined into every derivative of every integrator of
# every caller, its two copies of the rigid body made the UKF's kernels take minutes to compile
@standalone_kernel
def _rigid_body_payload(c1t, s1t, ct, st, omega1, omega2, p, mp, mpi):
    return rigid_body_folded(c1t, s1t, ct, st, omega1, omega2, p, mp, mpi,
                             fold_payload(p, mpi))


@kernel
def rigid_body_folded(c1t, s1t, ct, st, omega1, omega2, p, mp, mpi, fold):
    """:func:`rigid_body_load` with the jib already folded with mpi (fold = fold_payload(p,
    mpi)), to the bit the same: for a caller whose evaluations all share mpi and
    that folds it once a step (the particle filter: a standalone call per particle cost 57 ns
    a particle-step more, 419 against 361 us a step with gyro1,s2 on one thread)."""
    if mp == 0.0 and mpi == 0.0:
        return rigid_body_cs(c1t, s1t, ct, st, omega1, omega2, p)
    m11, m12, m22, c1, c2, g1, g2 = _rigid_body(c1t, s1t, ct, st, omega1, omega2, p, fold[0],
                                                fold[1], fold[2], fold[3])
    if mp != mpi:  # gravity is linear in the tip's mass: what mp adds to mpi pulls at T
        cphi, sphi = c1t * ct - s1t * st, s1t * ct + c1t * st
        dg = (mp - mpi) * p[L.GRAV]
        gt = dg * (p[L.TX] * cphi - p[L.TY] * sphi)
        g1 += dg * (p[L.O2X] * c1t - p[L.O2Y] * s1t) + gt
        g2 += gt
    return m11, m12, m22, c1, c2, g1, g2


@kernel
def _rigid_body(c1t, s1t, ct, st, omega1, omega2, p, m2, cx, cy, i2):
    """The rigid-body terms with the jib's mass m2, centre of mass (cx, cy) in its frame and
    inertia i2 about that centre."""
    m1, g = p[L.M1], p[L.GRAV]
    ax, ay = p[L.O2X], p[L.O2Y]
    # h = a . R(theta2) c2 and its derivative a . R(theta2 + pi/2) c2
    rx, ry = ct * cx - st * cy, st * cx + ct * cy
    h = ax * rx + ay * ry
    hp = -ax * ry + ay * rx
    cc = cx * cx + cy * cy
    m22 = i2 + m2 * cc
    m12 = m22 + m2 * h
    m11 = (p[L.I1] + m1 * (p[L.C1X] ** 2 + p[L.C1Y] ** 2) + i2
           + m2 * (ax * ax + ay * ay + cc + 2.0 * h))
    c1 = m2 * hp * (2.0 * omega1 * omega2 + omega2 * omega2)
    c2 = -m2 * hp * omega1 * omega1
    cphi, sphi = c1t * ct - s1t * st, s1t * ct + c1t * st  # phi2 = theta1 + theta2
    g2 = m2 * g * (cx * cphi - cy * sphi)
    g1 = (m1 * g * (p[L.C1X] * c1t - p[L.C1Y] * s1t) + m2 * g * (ax * c1t - ay * s1t) + g2)
    return m11, m12, m22, c1, c2, g1, g2


@kernel
def joint_accelerations(theta1, theta2, omega1, omega2, tau1, tau2, p):
    """Solve M qdd = tau - c - G for the two joint accelerations (rad/s^2)."""
    m11, m12, m22, c1, c2, g1, g2 = rigid_body(theta1, theta2, omega1, omega2, p)
    return solve_mass(m11, m12, m22, tau1 - c1 - g1, tau2 - c2 - g2)


@kernel
def solve_mass(m11, m12, m22, r1, r2):
    """qdd = M^-1 r for the symmetric 2x2 mass matrix."""
    det = m11 * m22 - m12 * m12
    return (m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det


@kernel
def friction_nominal(v, p):
    """Observer friction (N): Fc tanh(4 v / vs) + sigma2 v."""
    return p[L.FC] * math.tanh(4.0 * v / p[L.VS]) + p[L.SIGMA2] * v


@kernel
def deriv(th1, om1, th2, om2, pa1, pb1, pa2, pb2, p, d1=0.0, d2=0.0, mp=0.0, mpi=0.0):
    """Time derivative of the 4-state model, as a tuple (dtheta1, domega1, dtheta2, domega2);
    d1, d2 (N) add to the cylinder forces and mp (kg) hangs at the tip (the augmented UKF's
    unknowns, see deriv_cs)."""
    c1, s1, c2, s2 = math.cos(th1), math.sin(th1), math.cos(th2), math.sin(th2)
    return deriv_cs(c1, s1, lift_length_cs(c1, s1, p)[1], c2, s2, tilt_length_cs(c2, s2, p)[1],
                    om1, om2, pa1, pb1, pa2, pb2, p, d1, d2, mp, mpi)


@kernel
def deriv_cs(c1, s1, j1, c2, s2, j2, om1, om2, pa1, pb1, pa2, pb2, p, d1=0.0, d2=0.0, mp=0.0,
             mpi=0.0):
    """:func:`deriv` from the joint angles' cosines, sines and moment arms (which the UKF
    shares between sigma points that have the same angle). d1, d2: lumped forces (N) on the
    cylinders beyond the pressures' and the nominal friction (what pressure-sensor biases
    and worn seals add up to); mp, mpi: a payload (kg) at the tip, in the gravity torques and
    in the inertia (see rigid_body_load). At zero they change nothing, to the bit."""
    return accelerate(j1, j2, om1, om2, pa1, pb1, pa2, pb2, p, d1, d2,
                      rigid_body_load(c1, s1, c2, s2, om1, om2, p, mp, mpi))


@kernel
def deriv_folded(c1, s1, j1, c2, s2, j2, om1, om2, pa1, pb1, pa2, pb2, p, d1, d2, mp, mpi,
                 fold, th1, th2, b):
    """:func:`deriv_cs` with the jib folded with mpi once by the caller (see
    rigid_body_folded), at angles th1, th2 with a joint on its stop held (solve_held; b: the
    joint bounds): the particle filter's step."""
    return accelerate_held(om1, om2, pa1, pb1, pa2, pb2, p, d1, d2,
                           rigid_body_folded(c1, s1, c2, s2, om1, om2, p, mp, mpi, fold), j1, j2,
                           friction_nominal(j1 * om1, p), friction_nominal(j2 * om2, p), th1,
                           th2, b)


@kernel
def accelerate(j1, j2, om1, om2, pa1, pb1, pa2, pb2, p, d1, d2, rb):
    """The state's derivative from the rigid-body terms rb and the cylinders' forces."""
    return accelerate_with(om1, om2, pa1, pb1, pa2, pb2, p, d1, d2, rb, j1, j2,
                           friction_nominal(j1 * om1, p), friction_nominal(j2 * om2, p))


@kernel
def accelerate_with(om1, om2, pa1, pb1, pa2, pb2, p, d1, d2, rb, j1, j2, fr1, fr2):
    """:func:`accelerate` with the cylinders' nominal friction forces given (fr1 =
    friction_nominal(j1 om1), fr2 likewise), for a caller whose points share them (its
    tanh is the costliest term): to the bit the same."""
    r1, r2 = joint_torques(pa1, pb1, pa2, pb2, p, d1, d2, rb, j1, j2, fr1, fr2)
    a1, a2 = solve_mass(rb[0], rb[1], rb[2], r1, r2)
    return om1, a1, om2, a2


@kernel
def accelerate_held(om1, om2, pa1, pb1, pa2, pb2, p, d1, d2, rb, j1, j2, fr1, fr2, th1, th2,
                    b):
    """:func:`accelerate_with` at angles th1, th2 with a joint on its stop held there
    (:func:`solve_held`; b: the joint bounds)."""
    r1, r2 = joint_torques(pa1, pb1, pa2, pb2, p, d1, d2, rb, j1, j2, fr1, fr2)
    a1, a2 = solve_held(rb[0], rb[1], rb[2], r1, r2, th1, th2, b)
    return om1, a1, om2, a2


@kernel
def joint_torques(pa1, pb1, pa2, pb2, p, d1, d2, rb, j1, j2, fr1, fr2):
    """The right-hand side of M qdd = r: the cylinders' torques less the rigid-body terms."""
    aa, ab = p[L.AREA_A], p[L.AREA_B]
    f1 = pa1 * aa - pb1 * ab - fr1 + d1
    f2 = pa2 * aa - pb2 * ab - fr2 + d2
    _, _, _, k1, k2, g1, g2 = rb
    return j1 * f1 - k1 - g1, j2 * f2 - k2 - g2


@kernel
def solve_held(m11, m12, m22, r1, r2, th1, th2, b):
    """qdd = M^-1 r, but a joint on its stop that would be pushed further is held (qdd = 0
    there, the other joint on its own row of M r): the stop carries the push with a force the
    model does not have. On its stop: from the stroke's nominal end (b[5:9], see
    start.joint_bounds) to the filters' end stop (b[0:4]), which lies a slack beyond where
    the cylinder's position is measured, so that a reading past the nominal end moves the
    estimate (without the hold the model's push drove the rates there 0.04 to 0.1 rad/s off
    with the gyros measuring them). At the end stop itself the step's clamp does what it did
    (dynamics.end_stops), and where there is no slack nothing is held: a sigma point drawn
    beyond the stop is no crane on it (held, the UKF's theta1 with gyro1,s2 went from 0.032
    to 0.044 rad on the suite: its start's wide points moved the jib as held)."""
    a1, a2 = solve_mass(m11, m12, m22, r1, r2)
    held1 = pushed_into_stop(th1, a1, b, 0)
    if held1:
        a1, a2 = 0.0, r2 / m22
    if pushed_into_stop(th2, a2, b, 2):
        a1, a2 = (0.0 if held1 else r1 / m11), 0.0
    return a1, a2


@kernel
def pushed_into_stop(th, push, b, j):
    """Whether joint angle th (j = 0: theta1, 2: theta2) is on its stop, from the stroke's
    nominal end (b[5 + j], b[6 + j]) to the end stop (b[j], b[j + 1]), and ``push`` (its
    acceleration, or a step's change of its rate) drives it further."""
    return ((b[j] < th <= b[5 + j] and push < 0.0)
            or (b[6 + j] <= th < b[j + 1] and push > 0.0))


@kernel
def step_scalar(th1, om1, th2, om2, pa1, pb1, pa2, pb2, dt, p, method, d1=0.0, d2=0.0,
                mp=0.0, mpi=0.0):
    """One discrete step of length dt (s), inputs held; method EULER, HEUN or RK4 (d1, d2,
    mp: see deriv_cs)."""
    k1 = deriv(th1, om1, th2, om2, pa1, pb1, pa2, pb2, p, d1, d2, mp, mpi)
    if method == EULER:
        return th1 + dt * k1[0], om1 + dt * k1[1], th2 + dt * k1[2], om2 + dt * k1[3]
    if method == HEUN:
        k2 = deriv(th1 + dt * k1[0], om1 + dt * k1[1], th2 + dt * k1[2], om2 + dt * k1[3],
                   pa1, pb1, pa2, pb2, p, d1, d2, mp, mpi)
        hd = 0.5 * dt
        return (th1 + hd * (k1[0] + k2[0]), om1 + hd * (k1[1] + k2[1]),
                th2 + hd * (k1[2] + k2[2]), om2 + hd * (k1[3] + k2[3]))
    hd = 0.5 * dt
    k2 = deriv(th1 + hd * k1[0], om1 + hd * k1[1], th2 + hd * k1[2], om2 + hd * k1[3],
               pa1, pb1, pa2, pb2, p, d1, d2, mp, mpi)
    k3 = deriv(th1 + hd * k2[0], om1 + hd * k2[1], th2 + hd * k2[2], om2 + hd * k2[3],
               pa1, pb1, pa2, pb2, p, d1, d2, mp, mpi)
    k4 = deriv(th1 + dt * k3[0], om1 + dt * k3[1], th2 + dt * k3[2], om2 + dt * k3[3],
               pa1, pb1, pa2, pb2, p, d1, d2, mp, mpi)
    w = dt / 6.0
    return (th1 + w * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]),
            om1 + w * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]),
            th2 + w * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]),
            om2 + w * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3]))


@kernel
def step(x, u, dt, p, method, out):
    """Array form of :func:`step_scalar`: writes x(t + dt), shape (4,), into ``out``."""
    r = step_scalar(x[0], x[1], x[2], x[3], u[0], u[1], u[2], u[3], dt, p, method)
    out[0], out[1], out[2], out[3] = r[0], r[1], r[2], r[3]


@kernel
def measure(x, p, out):
    """Measurement function h(x): [s1 (m), s2 (m), gyro1 = omega1, gyro2 = omega1 + omega2]."""
    s1, _ = lift_length(x[L.TH1], p)
    s2, _ = tilt_length(x[L.TH2], p)
    out[L.S1], out[L.S2] = s1, s2
    out[L.GYRO1] = x[L.OM1]
    out[L.GYRO2] = x[L.OM1] + x[L.OM2]


#: number of derived (virtual-sensor) outputs; :func:`derived` writes them in the order of
#: appliance.core.channels.DERIVED_NAMES
ND = len(DERIVED_NAMES)


@kernel
def derived(x, u, p, out):
    """Virtual-sensor outputs from a state and the pressures: strokes (m), stroke rates (m/s),
    hydraulic cylinder forces pA AA - pB AB (N, friction excluded) and tip position (m)."""
    s1, j1 = lift_length(x[L.TH1], p)
    s2, j2 = tilt_length(x[L.TH2], p)
    derived_from(x, u, p, s1, j1, s2, j2, tip_position(x[L.TH1], x[L.TH2], p), out)


@kernel
def derived_from(x, u, p, s1, j1, s2, j2, tip, out):
    """:func:`derived` from the cylinder lengths and moment arms at x and the tip position
    (which the UKF has from its sigma points' geometry)."""
    out[0], out[1] = s1 - p[L.L1MIN], s2 - p[L.L2MIN]
    out[2], out[3] = j1 * x[L.OM1], j2 * x[L.OM2]
    out[4] = u[L.P1A] * p[L.AREA_A] - u[L.P1B] * p[L.AREA_B]
    out[5] = u[L.P2A] * p[L.AREA_A] - u[L.P2B] * p[L.AREA_B]
    out[6], out[7] = tip[0], tip[1]


@kernel
def holding_forces(theta1, theta2, p):
    """Cylinder forces F1, F2 (N) that hold the crane at rest at (theta1, theta2)."""
    _, j1 = lift_length(theta1, p)
    _, j2 = tilt_length(theta2, p)
    _, _, _, _, _, g1, g2 = rigid_body(theta1, theta2, 0.0, 0.0, p)
    return g1 / j1, g2 / j2


@kernel
def static_residual(theta1, theta2, u, p):
    """Joint torques (N m) left over at rest: tau(pressures) - G; zero where u holds the pose."""
    return static_residual_cs(math.cos(theta1), math.sin(theta1), math.cos(theta2),
                              math.sin(theta2), u, p)


@kernel
def static_residual_cs(c1, s1, c2, s2, u, p, d1=0.0, d2=0.0, mp=0.0):
    """:func:`static_residual` from the angles' cosines and sines, with lumped forces d1, d2
    (N) on the cylinders and a payload mp (kg) at the tip (the augmented UKF's unknowns)."""
    j1 = lift_length_cs(c1, s1, p)[1]
    j2 = tilt_length_cs(c2, s2, p)[1]
    rb = rigid_body_load(c1, s1, c2, s2, 0.0, 0.0, p, mp, mp)
    f1 = u[L.P1A] * p[L.AREA_A] - u[L.P1B] * p[L.AREA_B] + d1
    f2 = u[L.P2A] * p[L.AREA_A] - u[L.P2B] * p[L.AREA_B] + d2
    return j1 * f1 - rb[5], j2 * f2 - rb[6]


#: model codes of the filters' kernels: the crane; or linear, x+ = A x + B u, z = C x (A, B, C
#: in p), for the known-answer tests against the closed-form Kalman filter
CRANE, LINEAR = 0, 1


@kernel
def propagate(model, x0, x1, x2, x3, u, dt, p, method, d1=0.0, d2=0.0, mp=0.0, mpi=0.0):
    """x(t + dt) of one sigma point, as a tuple (d1, d2, mp: the crane's, see deriv_cs)."""
    if model == CRANE:
        return step_scalar(x0, x1, x2, x3, u[0], u[1], u[2], u[3], dt, p, method, d1, d2, mp,
                           mpi)
    r0, r1, r2, r3 = 0.0, 0.0, 0.0, 0.0
    for j in range(L.NU):
        r0 += p[16 + j] * u[j]
        r1 += p[20 + j] * u[j]
        r2 += p[24 + j] * u[j]
        r3 += p[28 + j] * u[j]
    return (r0 + p[0] * x0 + p[1] * x1 + p[2] * x2 + p[3] * x3,
            r1 + p[4] * x0 + p[5] * x1 + p[6] * x2 + p[7] * x3,
            r2 + p[8] * x0 + p[9] * x1 + p[10] * x2 + p[11] * x3,
            r3 + p[12] * x0 + p[13] * x1 + p[14] * x2 + p[15] * x3)


@kernel
def end_stops(th1, om1, th2, om2, b):
    """Clamp the angles to their range (b[0:4]); a rate that pushes into a stop is zeroed, and
    every rate is bounded by b[4] (the valves' flow limit with a margin): without a measurement
    of it a state far from the data would otherwise be flung to any speed by the model."""
    if th1 < b[0]:
        th1, om1 = b[0], max(om1, 0.0)
    elif th1 > b[1]:
        th1, om1 = b[1], min(om1, 0.0)
    if th2 < b[2]:
        th2, om2 = b[2], max(om2, 0.0)
    elif th2 > b[3]:
        th2, om2 = b[3], min(om2, 0.0)
    return th1, min(max(om1, -b[4]), b[4]), th2, min(max(om2, -b[4]), b[4])


@kernel
def stop_hold(th1, om1, th2, om2, r1, r3, b):
    """The rates at the end of a step of Heun or RK4 (r1, r3; om1, om2, th1, th2 at its start)
    with what the step added to push a joint on its stop further taken out: :func:`solve_held`
    for those integrators, on the whole step's change and without the other joint's own row
    (the Euler step, as shipped, holds in the acceleration itself)."""
    if pushed_into_stop(th1, r1 - om1, b, 0):
        r1 = om1
    if pushed_into_stop(th2, r3 - om2, b, 2):
        r3 = om2
    return r1, r3


@kernel
def observe(model, x0, x1, x2, x3, channel, p):
    """Channel ``channel`` of h(x)."""
    if model == CRANE:
        if channel == L.S1:
            return lift_length(x0, p)[0]
        if channel == L.S2:
            return tilt_length(x2, p)[0]
        if channel == L.GYRO1:
            return x1
        return x1 + x3
    b = 32 + channel * L.NX
    return p[b] * x0 + p[b + 1] * x1 + p[b + 2] * x2 + p[b + 3] * x3
