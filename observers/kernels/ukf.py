"""Unscented Kalman filter kernels: scaled sigma points, additive Q and R, channel masks.

Symbols: n = 4 states, m <= 4 present channels, x (n,), P (n, n), Q (n, n) process noise per
second (Q dt is added per step), R (4, 4) measurement noise, X sigma points (2n+1, n),
Z their measurements, S innovation covariance, K gain, w = [Wm0, Wc0, Wi, gamma] with
gamma = sqrt(n + lambda) and lambda = alpha^2 (n + kappa) - n.

Per step: X from chol(P) of the current estimate, X <- f(X) (predict over dt with the inputs
held); then, if any channel is present, sigma points redrawn from the predicted (x, P) (so Q
enters them), Z = h(X), update. P stays exactly symmetric: every update writes both
triangles from one value.
A failed Cholesky is repaired by adding a growing multiple of the identity (1e-9 of the mean
diagonal, x10 up to 8 times) and counted; what cannot be repaired, or a non-finite result,
leaves the last finite estimate in place and sets FLAG_DIVERGED.

Bounds (bnd, 5 values: theta1 lo/hi, theta2 lo/hi, largest |omega|): the cylinders' stroke ends
are end stops, applied to every propagated sigma point and to the estimate, and each variance
is capped at that of a uniform spread over its range (P <- D P D with D diagonal keeps it SPD),
so that a long spell without measurements leaves a wide but sane estimate.

Speed: the per-sigma-point functions take and return scalars, and the work arrays are indexed
in place rather than sliced, because each array view handed to a kernel costs an atomic
reference count (tens of ns, far more than the arithmetic here). Cosines and sines are the
costliest arithmetic: the points x +- gamma L[:, i] of a column share one cos and sin of the
column's angle offset (angle-sum formulas from the centre's), points with the centre's angle
(L is lower triangular: 7 of 9 for theta1, 3 for theta2) reuse the centre's geometry, and a
whole run carries the geometry of each step's estimate (computed for its derived outputs) into
the next step's centre: with the sensor set gyro1,s2, 10 cos/sin pairs a step instead of 20.
The angle sums round differently from cos and sin of the summed angle, by an ulp or two.
"""

import math

from observers.kernels import layout as L
from observers.kernels.geometry import (
    lift_length,
    lift_length_cs,
    tilt_length,
    tilt_length_cs,
    tip_position_cs,
)
from observers.kernels.jit import kernel
from observers.kernels.model import EULER, deriv_cs, derived_from, step_scalar

N = 4
NSIG = 2 * N + 1
CRANE, LINEAR = 0, 1  # model codes: the crane; x+ = A x + B u, z = C x (A, B, C in p)
FLAG_REPAIRED, FLAG_DIVERGED, FLAG_PREDICT_ONLY = 1, 2, 4
#: work arrays: sig (3, NSIG, N) = X, XF, Z; mats (6, N, N); vecs (NV, N)
SX, SXF, SZ = 0, 1, 2
ML, MS, MLS, MPXZ, MK, MPB = 0, 1, 2, 3, 4, 5
VX0, VZHAT, VY, VSY, VROW, VIDX = 0, 1, 2, 3, 4, 5
#: the geometry at the estimate's angles, [cos, sin, cylinder length, moment arm] of theta1
#: (row VG1) and theta2 (row VG2), see centre_geometry
VG1, VG2 = 6, 7
NV = 8


@kernel
def propagate(model, x0, x1, x2, x3, u, dt, p, method):
    """x(t + dt) of one sigma point, as a tuple."""
    if model == CRANE:
        return step_scalar(x0, x1, x2, x3, u[0], u[1], u[2], u[3], dt, p, method)
    r0, r1, r2, r3 = 0.0, 0.0, 0.0, 0.0
    for j in range(N):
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
    """Clamp the angles to their range; a rate that pushes into a stop is zeroed."""
    if th1 < b[0]:
        th1, om1 = b[0], max(om1, 0.0)
    elif th1 > b[1]:
        th1, om1 = b[1], min(om1, 0.0)
    if th2 < b[2]:
        th2, om2 = b[2], max(om2, 0.0)
    elif th2 > b[3]:
        th2, om2 = b[3], min(om2, 0.0)
    return th1, om1, th2, om2


@kernel
def limit_covariance(P, b):
    """Cap each variance at its range's (uniform spread), scaling rows and columns."""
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
    for i in range(N):
        for j in range(N):
            P[i, j] *= sc[i] * sc[j]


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
def _euler_point(sig, s, c1, s1, j1, c2, s2, j2, u, dt, p, bnd):
    """Sigma point s: XF = end_stops(X + dt f(X)) from the geometry at its angles."""
    th1, om1, th2, om2 = sig[SX, s, 0], sig[SX, s, 1], sig[SX, s, 2], sig[SX, s, 3]
    d = deriv_cs(c1, s1, j1, c2, s2, j2, om1, om2, u[0], u[1], u[2], u[3], p)
    r = end_stops(th1 + dt * d[0], om1 + dt * d[1], th2 + dt * d[2], om2 + dt * d[3], bnd)
    sig[SXF, s, 0], sig[SXF, s, 1], sig[SXF, s, 2], sig[SXF, s, 3] = r


@kernel
def _predict_euler_shared(u, dt, p, bnd, sig, mats, gamma, vecs):
    """Euler step of every sigma point of the crane (X = x +- gamma L[:, i], L = mats[ML]),
    from the centre's geometry in vecs[VG1], vecs[VG2]: the cos and sin of a point's angles by
    turn, a moment arm computed only where the angle differs from the centre's."""
    c1c, s1c, j1c = vecs[VG1, 0], vecs[VG1, 1], vecs[VG1, 3]
    c2c, s2c, j2c = vecs[VG2, 0], vecs[VG2, 1], vecs[VG2, 3]
    _euler_point(sig, 0, c1c, s1c, j1c, c2c, s2c, j2c, u, dt, p, bnd)
    for i in range(N):
        d1, d2 = gamma * mats[ML, 0, i], gamma * mats[ML, 2, i]
        c1p, s1p, c1m, s1m = turn(c1c, s1c, d1)
        c2p, s2p, c2m, s2m = turn(c2c, s2c, d2)
        j1p, j1m, j2p, j2m = j1c, j1c, j2c, j2c
        if d1 != 0.0:
            j1p, j1m = lift_length_cs(c1p, s1p, p)[1], lift_length_cs(c1m, s1m, p)[1]
        if d2 != 0.0:
            j2p, j2m = tilt_length_cs(c2p, s2p, p)[1], tilt_length_cs(c2m, s2m, p)[1]
        _euler_point(sig, 1 + i, c1p, s1p, j1p, c2p, s2p, j2p, u, dt, p, bnd)
        _euler_point(sig, 1 + N + i, c1m, s1m, j1m, c2m, s2m, j2m, u, dt, p, bnd)


@kernel
def _cylinder_length(c, cs, sn, p):
    return lift_length_cs(cs, sn, p)[0] if c == L.S1 else tilt_length_cs(cs, sn, p)[0]


@kernel
def _observe_crane(x, mats, sig, vecs, m, gamma, p):
    """Z = h(X) of the redrawn points X = x +- gamma L[:, i] (L = mats[ML]) on the m present
    channels: a cylinder length from the centre's cos and sin turned per column (turn)."""
    for a in range(m):
        c = int(vecs[VIDX, a])
        if c == L.S1 or c == L.S2:
            row = 0 if c == L.S1 else 2
            cc, sc = math.cos(x[row]), math.sin(x[row])
            zc = _cylinder_length(c, cc, sc, p)
            sig[SZ, 0, a] = zc
            for i in range(N):
                d = gamma * mats[ML, row, i]
                zp, zm = zc, zc
                if d != 0.0:
                    cp, sp, cm, sm = turn(cc, sc, d)
                    zp, zm = _cylinder_length(c, cp, sp, p), _cylinder_length(c, cm, sm, p)
                sig[SZ, 1 + i, a], sig[SZ, 1 + N + i, a] = zp, zm
        else:
            for s in range(NSIG):
                sig[SZ, s, a] = observe(CRANE, sig[SXF, s, 0], sig[SXF, s, 1], sig[SXF, s, 2],
                                        sig[SXF, s, 3], c, p)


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
    b = 32 + channel * N
    return p[b] * x0 + p[b + 1] * x1 + p[b + 2] * x2 + p[b + 3] * x3


@kernel
def _chol(mats, src, dst, n):
    """mats[dst] = chol(mats[src][:n, :n]) (lower); False if not positive definite."""
    for j in range(n):
        s = mats[src, j, j]
        for k in range(j):
            s -= mats[dst, j, k] * mats[dst, j, k]
        if not s > 0.0:  # also catches NaN
            return False
        d = math.sqrt(s)
        mats[dst, j, j] = d
        for i in range(j + 1, n):
            t = mats[src, i, j]
            for k in range(j):
                t -= mats[dst, i, k] * mats[dst, j, k]
            mats[dst, i, j] = t / d
        for i in range(j):
            mats[dst, i, j] = 0.0
    return True


@kernel
def _chol_repaired(mats, src, dst, n):
    """Cholesky with the diagonal-loading repair (mats[src] is loaded in place)."""
    if _chol(mats, src, dst, n):
        return True, False
    mean_diag = 0.0
    for i in range(n):
        mean_diag += abs(mats[src, i, i]) / n
    eps = 1e-9 * max(mean_diag, 1e-300)
    for _ in range(8):
        for i in range(n):
            mats[src, i, i] += eps
        if _chol(mats, src, dst, n):
            return True, True
        eps *= 10.0
    return False, True


@kernel
def _solve(mats, lo, vecs, v, n):
    """vecs[v] <- (L L^T)^-1 vecs[v] with L = mats[lo]."""
    for i in range(n):
        s = vecs[v, i]
        for k in range(i):
            s -= mats[lo, i, k] * vecs[v, k]
        vecs[v, i] = s / mats[lo, i, i]
    for i in range(n - 1, -1, -1):
        s = vecs[v, i]
        for k in range(i + 1, n):
            s -= mats[lo, k, i] * vecs[v, k]
        vecs[v, i] = s / mats[lo, i, i]


@kernel
def _sigma_points(x, mats, sig, dst, gamma):
    """sig[dst] = [x, x + gamma L_i, x - gamma L_i] with L = mats[ML]."""
    for j in range(N):
        sig[dst, 0, j] = x[j]
    for i in range(N):
        for j in range(N):
            sig[dst, 1 + i, j] = x[j] + gamma * mats[ML, j, i]
            sig[dst, 1 + N + i, j] = x[j] - gamma * mats[ML, j, i]


@kernel
def _restore(x, P, vecs, mats):
    for i in range(N):
        x[i] = vecs[VX0, i]
        for j in range(N):
            P[i, j] = mats[MPB, i, j]


@kernel
def _finite(x, P):
    for i in range(N):
        if not math.isfinite(x[i]):
            return False
        for j in range(N):
            if not math.isfinite(P[i, j]):
                return False
    return True


@kernel
def ukf_step(model, x, P, u, z, mask, dt, p, Q, R, w, bnd, method, sig, mats, vecs, innov, k,
             geometry_known=False):
    """One predict (if dt > 0) + update step, in place on x and P; returns (flags, nis).

    u: inputs held over the step (4,); z: measurements (4,); mask: channels present (4,) bool;
    innov[k, :] receives the innovation of present channels, NaN elsewhere. sig, mats, vecs:
    caller-owned work arrays (3, 9, 4), (6, 4, 4), (NV, 4). geometry_known: vecs[VG1],
    vecs[VG2] already hold centre_geometry(x) (a run's previous step computed it).
    """
    wm0, wc0, wi, gamma = w[0], w[1], w[2], w[3]
    flags = 0
    for i in range(N):
        vecs[VX0, i] = x[i]  # the last finite estimate, restored on divergence
        for j in range(N):
            mats[MPB, i, j] = P[i, j]
            mats[MS, i, j] = P[i, j]
    # sigma points of the current estimate (P is loaded in mats[MS] if it needs repair)
    ok, rep = _chol_repaired(mats, MS, ML, N)
    if rep:
        flags |= FLAG_REPAIRED
    if not ok:
        _restore(x, P, vecs, mats)
        return flags | FLAG_DIVERGED, math.nan
    _sigma_points(x, mats, sig, SX, gamma)
    # predict
    if dt > 0.0 and model == CRANE and method == EULER:
        if not geometry_known:
            centre_geometry(x, p, vecs)
        _predict_euler_shared(u, dt, p, bnd, sig, mats, gamma, vecs)
    else:
        for s in range(NSIG):
            if dt > 0.0:
                r = propagate(model, sig[SX, s, 0], sig[SX, s, 1], sig[SX, s, 2],
                              sig[SX, s, 3], u, dt, p, method)
                if model == CRANE:
                    r = end_stops(r[0], r[1], r[2], r[3], bnd)
                sig[SXF, s, 0], sig[SXF, s, 1], sig[SXF, s, 2], sig[SXF, s, 3] = r
            else:
                for j in range(N):
                    sig[SXF, s, j] = sig[SX, s, j]
    for j in range(N):
        acc = wm0 * sig[SXF, 0, j]
        for s in range(1, NSIG):
            acc += wi * sig[SXF, s, j]
        x[j] = acc
    for s in range(NSIG):  # deviations from the mean, into X (no longer needed)
        for j in range(N):
            sig[SX, s, j] = sig[SXF, s, j] - x[j]
    for i in range(N):
        for j in range(i + 1):
            acc = 0.0
            for s in range(1, NSIG):
                acc += sig[SX, s, i] * sig[SX, s, j]
            acc = wi * acc + wc0 * sig[SX, 0, i] * sig[SX, 0, j]
            if dt > 0.0:
                acc += Q[i, j] * dt
            P[i, j] = acc
            P[j, i] = acc
    if model == CRANE:
        limit_covariance(P, bnd)
    # the present channels, compacted: vecs[VIDX, a] holds the a-th present channel
    m = 0
    for c in range(4):
        innov[k, c] = math.nan
        if mask[c]:
            vecs[VIDX, m] = c
            m += 1
    nis = math.nan
    if m == 0:
        flags |= FLAG_PREDICT_ONLY
    else:
        # redraw the sigma points from the predicted estimate, so that Q enters the update
        for i in range(N):
            for j in range(N):
                mats[MS, i, j] = P[i, j]
        ok, rep = _chol_repaired(mats, MS, ML, N)
        if rep:
            flags |= FLAG_REPAIRED
            for i in range(N):
                P[i, i] = mats[MS, i, i]
        if not ok:
            _restore(x, P, vecs, mats)
            return flags | FLAG_DIVERGED, math.nan
        _sigma_points(x, mats, sig, SXF, gamma)
        if model == CRANE:
            _observe_crane(x, mats, sig, vecs, m, gamma, p)
        else:
            for s in range(NSIG):
                x0, x1, x2, x3 = sig[SXF, s, 0], sig[SXF, s, 1], sig[SXF, s, 2], sig[SXF, s, 3]
                for a in range(m):
                    sig[SZ, s, a] = observe(model, x0, x1, x2, x3, int(vecs[VIDX, a]), p)
        for a in range(m):
            acc = 0.0
            for s in range(1, NSIG):
                acc += sig[SZ, s, a]
            vecs[VZHAT, a] = wm0 * sig[SZ, 0, a] + wi * acc
        for s in range(NSIG):  # measurement deviations, in place
            for a in range(m):
                sig[SZ, s, a] -= vecs[VZHAT, a]
        for a in range(m):
            ca = int(vecs[VIDX, a])
            for b in range(a + 1):
                acc = 0.0
                for s in range(1, NSIG):
                    acc += sig[SZ, s, a] * sig[SZ, s, b]
                acc = wi * acc + wc0 * sig[SZ, 0, a] * sig[SZ, 0, b] + R[ca, int(vecs[VIDX, b])]
                mats[MS, a, b] = acc
                mats[MS, b, a] = acc
            # the redrawn points deviate from x by +-gamma L[:, c] (the centre by 0), so
            # Pxz = Wi gamma sum_c L[:, c] (Z[1 + c] - Z[1 + N + c])
            for i in range(N):
                acc = 0.0
                for c in range(i + 1):
                    acc += mats[ML, i, c] * (sig[SZ, 1 + c, a] - sig[SZ, 1 + N + c, a])
                mats[MPXZ, i, a] = wi * gamma * acc
        ok, rep = _chol_repaired(mats, MS, MLS, m)
        if rep:
            flags |= FLAG_REPAIRED
        if not ok:
            _restore(x, P, vecs, mats)
            return flags | FLAG_DIVERGED, math.nan
        for a in range(m):
            ca = int(vecs[VIDX, a])
            y = z[ca] - vecs[VZHAT, a]
            vecs[VY, a] = y
            vecs[VSY, a] = y
            innov[k, ca] = y
        _solve(mats, MLS, vecs, VSY, m)  # S^-1 y
        nis = 0.0
        for a in range(m):
            nis += vecs[VY, a] * vecs[VSY, a]
        # K = Pxz S^-1, one row at a time: S K[i]^T = Pxz[i]^T
        for i in range(N):
            for a in range(m):
                vecs[VROW, a] = mats[MPXZ, i, a]
            _solve(mats, MLS, vecs, VROW, m)
            for a in range(m):
                mats[MK, i, a] = vecs[VROW, a]
        for i in range(N):
            acc = 0.0
            for a in range(m):
                acc += mats[MK, i, a] * vecs[VY, a]
            x[i] += acc
        # P -= K S K^T  (= K Pxz^T)
        for i in range(N):
            for j in range(i + 1):
                acc = 0.0
                for a in range(m):
                    acc += mats[MK, i, a] * mats[MPXZ, j, a]
                P[i, j] -= acc
                P[j, i] = P[i, j]
    if model == CRANE:
        r = end_stops(x[0], x[1], x[2], x[3], bnd)
        x[0], x[1], x[2], x[3] = r[0], r[1], r[2], r[3]
    if not _finite(x, P):
        _restore(x, P, vecs, mats)
        return flags | FLAG_DIVERGED, math.nan
    return flags, nis


@kernel
def ukf_run(model, x, P, u_hold, u_now, z, mask, dt, p, Q, R, w, bnd, method, sig, mats, vecs,
            out_x, out_p, out_innov, out_nis, out_derived, out_flags):
    """Run k steps (k = z.shape[0]) in one loop, state in place; for whole files and batches.

    u_hold[k]: inputs held over the interval ending at sample k; u_now[k]: the inputs at sample
    k (for derived outputs); dt[k] (s); outputs per step: state, covariance, innovation, NIS,
    derived outputs (crane model only) and flags. The geometry computed for step k's derived
    outputs is step k + 1's centre sigma point's.
    """
    for k in range(z.shape[0]):
        flags, nis = ukf_step(model, x, P, u_hold[k], z[k], mask[k], dt[k], p, Q, R, w, bnd,
                              method, sig, mats, vecs, out_innov, k, model == CRANE and k > 0)
        out_flags[k] = flags
        out_nis[k] = nis
        for i in range(N):
            out_x[k, i] = x[i]
            for j in range(N):
                out_p[k, i, j] = P[i, j]
        if model == CRANE:
            centre_geometry(x, p, vecs)
            derived_centre(x, u_now[k], p, vecs, out_derived[k])
