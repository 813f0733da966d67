"""The UKF's sigma points on the crane model, with shared trigonometry: the points x +- gamma
L[:, i] of a column share one cos and sin of the column's angle offset (angle sums from the
centre's, ``turn``), points with the centre's angle reuse the centre's geometry, and a run
carries each estimate's geometry (``centre_geometry``, computed for its derived outputs) into
the next step's centre. The angle sums round differently from cos and sin of the summed
angle, by an ulp or two.

Augmented states (after the crane's 4, see ukf_work) sit below the angles in the lower
triangular L, so their columns never move an angle: those points reuse the centre's geometry
whole. They are constant over a step (random walks: Q gives their spread); the lumped forces
and the payload enter the dynamics (deriv_cs), the gyro biases their gyro's measurement.
"""

import math

from appliance.core.jit import kernel, standalone_kernel
from observers.kernels.ukf_work import (
    A_B1,
    A_B2,
    A_F1,
    A_F2,
    A_MP,
    A_W1,
    A_W2,
    AUG_UNIT,
    ML,
    SX,
    SXF,
    SZ,
    VG1,
    VG2,
    VIDX,
    N,
)
from observers.model import layout as L
from observers.model.dynamics import (
    CRANE,
    accelerate_held,
    accelerate_with,
    derived_from,
    end_stops,
    fold_payload,
    friction_nominal,
    propagate,
    rigid_body_folded,
    stop_hold,
)
from observers.model.geometry import lift_length_cs, tilt_length_cs, tip_position_cs

#: the lightest payload a sigma point's gravity torques are given, as a share of the jib's
#: mass: a payload a little below zero stands for a jib lighter than the nominal one
PAYLOAD_FLOOR = -0.5


@kernel
def _sigma_points(x, mats, sig, dst, gamma):
    """sig[dst] = [x, x + gamma L_i, x - gamma L_i] with L = mats[ML] (n = x.size)."""
    n = x.shape[0]
    for j in range(n):
        sig[dst, 0, j] = x[j]
    for i in range(n):
        for j in range(n):
            sig[dst, 1 + i, j] = x[j] + gamma * mats[ML, j, i]
            sig[dst, 1 + n + i, j] = x[j] - gamma * mats[ML, j, i]


@kernel
def aug_value(sig, dst, s, aug, a):
    """Augmented unknown a (A_F1 ...) of sigma point s of sig[dst] in SI (the state holds it
    in AUG_UNIT); 0 where not estimated."""
    return sig[dst, s, aug[a]] * AUG_UNIT[a] if aug[a] >= 0 else 0.0


@kernel
def loads(sig, dst, s, aug, p):
    """(d1, d2, mp, mpi) of sigma point s: the lumped cylinder forces, its payload (in the
    gravity torques) and the centre point's (in the inertia; see rigid_body_load). The inertia
    never takes a payload below zero: a point mass of -30 kg at the tip would leave the jib
    almost no inertia (the nominal jib's 146 kg m^2 about its pin falls to 6), its dynamics 25
    times faster than a 1 ms step can follow, and the filter would diverge."""
    mp = max(aug_value(sig, dst, s, aug, A_MP), PAYLOAD_FLOOR * p[L.M2])
    mpi = max(aug_value(sig, dst, 0, aug, A_MP), 0.0)
    return aug_value(sig, dst, s, aug, A_F1), aug_value(sig, dst, s, aug, A_F2), mp, mpi


@kernel
def wear(sig, dst, s, aug):
    """The wear of sigma point s's cylinders (0 where not estimated)."""
    return aug_value(sig, dst, s, aug, A_W1), aug_value(sig, dst, s, aug, A_W2)


@kernel
def worn(f, w, v, p):
    """A cylinder's friction f (friction_nominal at rod speed v) with its wear w: f (1 + w g),
    g = 1 - exp(-(v / vs)^2) the share of the sliding friction, 0 at rest: there the model's
    friction is a stiff damper standing for stiction, which wear does not scale."""
    if w == 0.0:
        return f
    r = v / p[L.VS]
    return f * (1.0 + w * (1.0 - math.exp(-r * r)))


@kernel
def centre_geometry(x, p, vecs):
    """vecs[VG1], vecs[VG2] = the geometry at x's angles (the centre sigma point's)."""
    c1, s1 = math.cos(x[0]), math.sin(x[0])
    c2, s2 = math.cos(x[2]), math.sin(x[2])
    l1, j1 = lift_length_cs(c1, s1, p)
    l2, j2 = tilt_length_cs(c2, s2, p)
    vecs[VG1, 0], vecs[VG1, 1], vecs[VG1, 2], vecs[VG1, 3] = c1, s1, l1, j1
    vecs[VG2, 0], vecs[VG2, 1], vecs[VG2, 2], vecs[VG2, 3] = c2, s2, l2, j2


@kernel
def derived_centre(x, u, p, vecs, out):
    """model.derived at x from its geometry in vecs (tip angle phi2 by the angle sum)."""
    c1, s1, c2, s2 = vecs[VG1, 0], vecs[VG1, 1], vecs[VG2, 0], vecs[VG2, 1]
    tip = tip_position_cs(c1, s1, c1 * c2 - s1 * s2, s1 * c2 + c1 * s2, p)
    derived_from(x, u, p, vecs[VG1, 2], vecs[VG1, 3], vecs[VG2, 2], vecs[VG2, 3], tip, out)


@kernel
def turn(c, s, d):
    """cos and sin of a + d and of a - d from c = cos a, s = sin a: one cos and sin of d for
    both (exactly c, s when d = 0, at no cost)."""
    if d == 0.0:
        return c, s, c, s
    cd, sd = math.cos(d), math.sin(d)
    return c * cd - s * sd, s * cd + c * sd, c * cd + s * sd, s * cd - c * sd


@kernel
def _euler_point(sig, s, c1, s1, j1, c2, s2, j2, u, dt, p, bnd, aug, n, fold, fr, hold):
    """Sigma point s: XF = end_stops(X + dt f(X)) from the geometry at its angles, a joint on
    its stop held (dynamics.solve_held; fold: the jib folded with the centre's payload, the
    same for every point: dynamics.fold_payload; fr: the centre's j1, omega1, j2, omega2 and
    nominal friction forces, which a point whose arm and rate equal the centre's shares;
    hold: whether any point of the step can be on a stop, see _may_hold)."""
    th1, om1, th2, om2 = sig[SX, s, 0], sig[SX, s, 1], sig[SX, s, 2], sig[SX, s, 3]
    d1, d2, mp, mpi = loads(sig, SX, s, aug, p)
    w1, w2 = wear(sig, SX, s, aug)
    f1 = worn(fr[2] if j1 == fr[0] and om1 == fr[1] else friction_nominal(j1 * om1, p), w1,
              j1 * om1, p)
    f2 = worn(fr[5] if j2 == fr[3] and om2 == fr[4] else friction_nominal(j2 * om2, p), w2,
              j2 * om2, p)
    rb = rigid_body_folded(c1, s1, c2, s2, om1, om2, p, mp, mpi, fold)
    if hold:
        d = accelerate_held(om1, om2, u[0], u[1], u[2], u[3], p, d1, d2, rb, j1, j2, f1, f2,
                            th1, th2, bnd)
    else:  # the same bits where nothing is held, without its tests at every point
        d = accelerate_with(om1, om2, u[0], u[1], u[2], u[3], p, d1, d2, rb, j1, j2, f1, f2)
    r = end_stops(th1 + dt * d[0], om1 + dt * d[1], th2 + dt * d[2], om2 + dt * d[3], bnd)
    sig[SXF, s, 0], sig[SXF, s, 1], sig[SXF, s, 2], sig[SXF, s, 3] = r
    for j in range(N, n):
        sig[SXF, s, j] = sig[SX, s, j]


@kernel
def _moves_the_crane(mats, i, aug):
    """Whether column i of L = mats[ML] moves a point's crane state or what enters its
    dynamics (the lumped forces, the payload, the wear). A gyro bias's column does neither:
    its points step exactly as the centre does."""
    for j in range(N):
        if mats[ML, j, i] != 0.0:
            return True
    for a in (A_F1, A_F2, A_MP, A_W1, A_W2):
        if aug[a] >= 0 and mats[ML, aug[a], i] != 0.0:
            return True
    return False


@kernel
def _copy_centre_step(sig, s, n):
    """Sigma point s steps as the centre: the centre's stepped crane state, its own unknowns
    (bit for bit what _euler_point would give it)."""
    for j in range(N):
        sig[SXF, s, j] = sig[SXF, 0, j]
    for j in range(N, n):
        sig[SXF, s, j] = sig[SX, s, j]


@kernel
def _may_hold(sig, mats, gamma, bnd):
    """Whether a sigma point of this step can be on a stop (dynamics.solve_held): the points'
    theta1 lie within gamma |L[0, 0]| of the centre's and theta2 within gamma times the
    largest of |L[2, 0:3]| (L lower triangular), and a stop without slack holds nothing."""
    r1 = gamma * abs(mats[ML, 0, 0])
    r2 = gamma * max(abs(mats[ML, 2, 0]), abs(mats[ML, 2, 1]), abs(mats[ML, 2, 2]))
    t1, t2 = sig[SX, 0, 0], sig[SX, 0, 2]
    return ((bnd[0] < bnd[5] and t1 - r1 <= bnd[5]) or (bnd[6] < bnd[1] and t1 + r1 >= bnd[6])
            or (bnd[2] < bnd[7] and t2 - r2 <= bnd[7])
            or (bnd[8] < bnd[3] and t2 + r2 >= bnd[8]))


@kernel
def _predict_euler_shared(u, dt, p, bnd, sig, mats, gamma, vecs, aug, n):
    """Euler step of every sigma point of the crane (X = x +- gamma L[:, i], L = mats[ML]),
    from the centre's geometry in vecs[VG1], vecs[VG2]: the cos and sin of a point's angles by
    turn, a moment arm computed only where the angle differs from the centre's; the points of
    a column that moves neither the crane nor its dynamics (a gyro bias's) copy the centre's
    step. The jib is folded with the centre's payload once for all points (each point's own
    fold cost a standalone call and two divisions, the same for every point)."""
    c1c, s1c, j1c = vecs[VG1, 0], vecs[VG1, 1], vecs[VG1, 3]
    c2c, s2c, j2c = vecs[VG2, 0], vecs[VG2, 1], vecs[VG2, 3]
    fold = fold_payload(p, loads(sig, SX, 0, aug, p)[3])
    om1c, om2c = sig[SX, 0, 1], sig[SX, 0, 3]
    fr = (j1c, om1c, friction_nominal(j1c * om1c, p), j2c, om2c, friction_nominal(j2c * om2c, p))
    hold = _may_hold(sig, mats, gamma, bnd)
    _euler_point(sig, 0, c1c, s1c, j1c, c2c, s2c, j2c, u, dt, p, bnd, aug, n, fold, fr, hold)
    for i in range(n):
        if not _moves_the_crane(mats, i, aug):
            _copy_centre_step(sig, 1 + i, n)
            _copy_centre_step(sig, 1 + n + i, n)
            continue
        d1, d2 = gamma * mats[ML, 0, i], gamma * mats[ML, 2, i]
        c1p, s1p, c1m, s1m = turn(c1c, s1c, d1)
        c2p, s2p, c2m, s2m = turn(c2c, s2c, d2)
        j1p, j1m, j2p, j2m = j1c, j1c, j2c, j2c
        if d1 != 0.0:
            j1p, j1m = lift_length_cs(c1p, s1p, p)[1], lift_length_cs(c1m, s1m, p)[1]
        if d2 != 0.0:
            j2p, j2m = tilt_length_cs(c2p, s2p, p)[1], tilt_length_cs(c2m, s2m, p)[1]
        _euler_point(sig, 1 + i, c1p, s1p, j1p, c2p, s2p, j2p, u, dt, p, bnd, aug, n, fold,
                     fr, hold)
        _euler_point(sig, 1 + n + i, c1m, s1m, j1m, c2m, s2m, j2m, u, dt, p, bnd, aug, n,
                     fold, fr, hold)


@kernel
def _gyro_reading(om1, om2, bias, jib, unit):
    """A gyro's reading of a point with rates om1, om2 and that gyro's bias (in the state's
    unit; 0 where not estimated): the sums dynamics.observe and aug_value form, to the bit."""
    return (om1 + om2 if jib else om1) + bias * unit


@kernel
def _cylinder_length(c, cs, sn, p):
    return lift_length_cs(cs, sn, p)[0] if c == L.S1 else tilt_length_cs(cs, sn, p)[0]


@kernel
def _observe_crane(x, mats, sig, vecs, m, gamma, p, aug):
    """Z = h(X) of the points X = x +- gamma L[:, i] (L = mats[ML]) redrawn from the predicted
    estimate, on the m present channels, from x and L alone (the points themselves are not
    formed): a cylinder length from the centre's cos and sin turned per column (turn); a
    gyro its rate plus its bias where that is estimated, from the point's entries x +- gamma
    L[:, i] of those alone (the same bits as from the formed points)."""
    n = x.shape[0]
    for a in range(m):
        c = int(vecs[VIDX, a])
        if c == L.S1 or c == L.S2:
            row = 0 if c == L.S1 else 2
            cc, sc = math.cos(x[row]), math.sin(x[row])
            zc = _cylinder_length(c, cc, sc, p)
            sig[SZ, 0, a] = zc
            for i in range(n):
                d = gamma * mats[ML, row, i]
                zp, zm = zc, zc
                if d != 0.0:
                    cp, sp, cm, sm = turn(cc, sc, d)
                    zp, zm = _cylinder_length(c, cp, sp, p), _cylinder_length(c, cm, sm, p)
                sig[SZ, 1 + i, a], sig[SZ, 1 + n + i, a] = zp, zm
        else:
            jib = c == L.GYRO2  # gyro 2 reads the jib's absolute rate, omega1 + omega2
            jb = aug[A_B2] if jib else aug[A_B1]
            unit = AUG_UNIT[A_B2] if jib else AUG_UNIT[A_B1]
            b = x[jb] if jb >= 0 else 0.0
            sig[SZ, 0, a] = _gyro_reading(x[1], x[3], b, jib, unit)
            for i in range(n):
                g1, g3 = gamma * mats[ML, 1, i], gamma * mats[ML, 3, i]
                gb = gamma * mats[ML, jb, i] if jb >= 0 else 0.0
                sig[SZ, 1 + i, a] = _gyro_reading(x[1] + g1, x[3] + g3, b + gb, jib, unit)
                sig[SZ, 1 + n + i, a] = _gyro_reading(x[1] - g1, x[3] - g3, b - gb, jib, unit)


# compiled on its own, not inlined: the shared Euler step (above) is the shipped one; the
# other integrators inlined into every caller of ukf_step doubled its compile time
@standalone_kernel
def _predict_each(model, u, dt, p, bnd, method, aug, sig, nsig, n):
    """Each sigma point stepped on its own (the linear model, Heun, RK4, or dt = 0)."""
    for s in range(nsig):
        if dt > 0.0:
            d1, d2, mp, mpi = loads(sig, SX, s, aug, p)
            w1, w2 = wear(sig, SX, s, aug)
            if model == CRANE and (w1 != 0.0 or w2 != 0.0):  # the wear's share of the
                # friction held over the step as a force, at its start (Euler's own step)
                th1, th2 = sig[SX, s, 0], sig[SX, s, 2]
                v1 = lift_length_cs(math.cos(th1), math.sin(th1), p)[1] * sig[SX, s, 1]
                v2 = tilt_length_cs(math.cos(th2), math.sin(th2), p)[1] * sig[SX, s, 3]
                f1, f2 = friction_nominal(v1, p), friction_nominal(v2, p)
                d1 -= worn(f1, w1, v1, p) - f1
                d2 -= worn(f2, w2, v2, p) - f2
            r = propagate(model, sig[SX, s, 0], sig[SX, s, 1], sig[SX, s, 2], sig[SX, s, 3], u,
                          dt, p, method, d1, d2, mp, mpi)
            if model == CRANE:
                r1, r3 = stop_hold(sig[SX, s, 0], sig[SX, s, 1], sig[SX, s, 2], sig[SX, s, 3],
                                   r[1], r[3], bnd)
                r = end_stops(r[0], r1, r[2], r3, bnd)
            sig[SXF, s, 0], sig[SXF, s, 1], sig[SXF, s, 2], sig[SXF, s, 3] = r
            for j in range(N, n):
                sig[SXF, s, j] = sig[SX, s, j]
        else:
            for j in range(n):
                sig[SXF, s, j] = sig[SX, s, j]
