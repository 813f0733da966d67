"""Unscented Kalman filter kernels: scaled sigma points, additive Q and R, channel masks.

Symbols: n states (the crane's 4, and up to 5 augmented unknowns after them, placed by
``aug``: see ukf_work), m <= 4 present channels, x (n,), P (n, n), Q (n, n) process noise per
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

Bounds (bnd, 13 values, start.joint_bounds: theta1 lo/hi, theta2 lo/hi, largest |omega|,
the nominal ends the first four pass by a slack, the end stops of an estimate on its stop:
ukf_work.on_stop_bounds): the cylinders' stroke ends
are end stops, applied to every propagated sigma point and to the estimate, and each variance
is capped at that of a uniform spread over its range (P <- D P D with D diagonal keeps it SPD),
so that a long spell without measurements leaves a wide but sane estimate. At or past a
nominal stroke end (within ukf_work.STOP_REACH) the crane is held by a force the model does
not have: a joint on its stop is held against the push (dynamics.solve_held; stop_hold for
Heun and RK4), and the update holds the augmented unknowns (ukf_work.correct, Schmidt's
consider update).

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

from appliance.core.jit import borrow, kernel
from observers.kernels.mismatch import (  # noqa: F401
    FLAG_MISMATCH,
    MC_FLOOR1,
    MC_FLOOR2,
    MC_HOLD_NIS,
    MC_PAYLOAD_VAR,
    MC_TAU1,
    MC_TAU2,
)
from observers.kernels.ukf_consistency import (
    MON_LIFT,
    MON_STEP,
    follow_payload_step,
    keep_spread_at_stop,
    limit_covariance,
    monitor,
    report_doubt,
)
from observers.kernels.ukf_sigma import (
    _observe_crane,
    _predict_each,
    _predict_euler_shared,
    _sigma_points,
    centre_geometry,
    derived_centre,
)
from observers.kernels.ukf_work import (  # noqa: F401 (the flags: K.FLAG_* for callers)
    A_B1,
    A_MP,
    AUG_UNIT,
    FLAG_DIVERGED,
    FLAG_PREDICT_ONLY,
    FLAG_REPAIRED,
    MK,
    ML,
    MLS,
    MPB,
    MPXZ,
    MS,
    NA,
    SX,
    SXF,
    SZ,
    VB,
    VG1,
    VG2,
    VIDX,
    VSY,
    VX0,
    VY,
    VZHAT,
    N,
    _chol_repaired,
    _solve,
    at_stop,
    correct,
    correct_holding,
    on_stop_bounds,
)
from observers.model.dynamics import CRANE, EULER, end_stops, observe


@kernel
def _restore(x, P, vecs, mats):
    n = x.shape[0]
    for i in range(n):
        x[i] = vecs[VX0, i]
        for j in range(n):
            P[i, j] = mats[MPB, i, j]


@kernel
def _finite(x, P):
    n = x.shape[0]
    for i in range(n):
        if not math.isfinite(x[i]):
            return False
        for j in range(n):
            if not math.isfinite(P[i, j]):
                return False
    return True


@kernel
def _gain(mats, n, m):
    """K = Pxz S^-1 (mats[MK] from mats[MPXZ] and S's factor mats[MLS]): S K[i]^T = Pxz[i]^T
    solved as _solve solves it, each row's operations in the same order (the same bits), the
    rows side by side so that their divisions overlap instead of each waiting on the last."""
    for i in range(n):
        for a in range(m):
            mats[MK, i, a] = mats[MPXZ, i, a]
    for a in range(m):
        d = mats[MLS, a, a]
        for i in range(n):
            t = mats[MK, i, a]
            for k in range(a):
                t -= mats[MLS, a, k] * mats[MK, i, k]
            mats[MK, i, a] = t / d
    for a in range(m - 1, -1, -1):
        d = mats[MLS, a, a]
        for i in range(n):
            t = mats[MK, i, a]
            for k in range(a + 1, m):
                t -= mats[MLS, k, a] * mats[MK, i, k]
            mats[MK, i, a] = t / d


@kernel
def _diverged(x, P, vecs, mats, flags):
    """The divergence exit: the last finite estimate back in place, FLAG_DIVERGED, NIS NaN."""
    _restore(x, P, vecs, mats)
    return flags | FLAG_DIVERGED, math.nan


# A long kernel on purpose: split into phases (predict, redraw and observe, innovation
# moments, correct), each an inlined kernel of its own, the whole-run call took 1.45 instead
# of 1.20 us per step and the per-sample call 3.25 instead of 3.05 (boomstate bench's data,
# one session): every inlined call still counts references to the half-dozen arrays it is
# handed. The phases are marked by comments instead; the rare exits share _diverged.
@kernel
def ukf_step(model, x, P, u, z, mask, dt, p, Q, R, w, bounds, method, aug, sig, mats, vecs,
             innov, k, geometry_known=False, hold_nis=0.0, raised=False):
    """One predict (if dt > 0) + update step, in place on x and P; returns (flags, nis).

    u: inputs held over the step (4,); z: measurements (4,); mask: channels present (4,) bool;
    aug (NA,): where each augmented unknown sits in x (-1: not estimated; all -1 on the linear
    model); innov[k, :] receives the innovation of present channels, NaN elsewhere. sig,
    mats, vecs: caller-owned work arrays of ukf_work's shapes. geometry_known: vecs[VG1],
    vecs[VG2] already hold centre_geometry(x) (a run's previous step computed it). hold_nis
    > 0 (and a payload estimated): the update holds the lumped forces and the wear
    (ukf_work.correct_holding) where this step's NIS per channel is above it, or where
    ``raised`` (the payload-step detector, after the last step).
    """
    wm0, wc0, wi, gamma = w[0], w[1], w[2], w[3]
    bnd = vecs[VB] if model == CRANE and on_stop_bounds(x, P, bounds, vecs) else bounds
    n = x.shape[0]
    nsig = 2 * n + 1
    flags = 0
    for i in range(n):
        vecs[VX0, i] = x[i]  # the last finite estimate, restored on divergence
        for j in range(n):
            mats[MPB, i, j] = P[i, j]
            mats[MS, i, j] = P[i, j]
    for i in range(u.shape[0]):  # the end stops would bound what an infinite input does to
        if not math.isfinite(u[i]):  # the rates, and hide that it means nothing
            return _diverged(x, P, vecs, mats, flags)
    # sigma points of the current estimate (P is loaded in mats[MS] if it needs repair)
    ok, rep = _chol_repaired(mats, MS, ML, n)
    if rep:
        flags |= FLAG_REPAIRED
    if not ok:
        return _diverged(x, P, vecs, mats, flags)
    _sigma_points(x, mats, sig, SX, gamma)
    # predict
    if dt > 0.0 and model == CRANE and method == EULER:
        if not geometry_known:
            centre_geometry(x, p, vecs)
        _predict_euler_shared(u, dt, p, bnd, sig, mats, gamma, vecs, aug, n)
    else:
        _predict_each(model, u, dt, p, bnd, method, aug, sig, nsig, n)
    for j in range(n):
        acc = wm0 * sig[SXF, 0, j]
        for s in range(1, nsig):
            acc += wi * sig[SXF, s, j]
        x[j] = acc
    for s in range(nsig):  # deviations from the mean, into X (no longer needed)
        for j in range(n):
            sig[SX, s, j] = sig[SXF, s, j] - x[j]
    # four entries of a row at a time, each its own sum in the same order as one at a time
    # (the same bits): one entry's chain of additions waits on each addition's latency, four
    # interleaved fill it
    for i in range(n):
        for j0 in range(0, i + 1, 4):
            j1, j2, j3 = min(j0 + 1, i), min(j0 + 2, i), min(j0 + 3, i)
            a0, a1, a2, a3 = 0.0, 0.0, 0.0, 0.0
            for s in range(1, nsig):
                xi = sig[SX, s, i]
                a0 += xi * sig[SX, s, j0]
                a1 += xi * sig[SX, s, j1]
                a2 += xi * sig[SX, s, j2]
                a3 += xi * sig[SX, s, j3]
            for q in range(min(4, i + 1 - j0)):
                j = j0 + q
                acc = a0 if q == 0 else (a1 if q == 1 else (a2 if q == 2 else a3))
                acc = wi * acc + wc0 * sig[SX, 0, i] * sig[SX, 0, j]
                if dt > 0.0:
                    acc += Q[i, j] * dt
                P[i, j] = acc
                P[j, i] = acc
    if model == CRANE:
        keep_spread_at_stop(P, sig, nsig, 0, bnd[0], bnd[1], mats)
        keep_spread_at_stop(P, sig, nsig, 2, bnd[2], bnd[3], mats)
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
        for i in range(n):
            for j in range(n):
                mats[MS, i, j] = P[i, j]
        ok, rep = _chol_repaired(mats, MS, ML, n)
        if rep:
            flags |= FLAG_REPAIRED
            for i in range(n):
                P[i, i] = mats[MS, i, i]
        if not ok:
            return _diverged(x, P, vecs, mats, flags)
        if model == CRANE:
            _observe_crane(x, mats, sig, vecs, m, gamma, p, aug)
        else:
            _sigma_points(x, mats, sig, SXF, gamma)
            for s in range(nsig):
                x0, x1, x2, x3 = sig[SXF, s, 0], sig[SXF, s, 1], sig[SXF, s, 2], sig[SXF, s, 3]
                for a in range(m):
                    sig[SZ, s, a] = observe(model, x0, x1, x2, x3, int(vecs[VIDX, a]), p)
        for a in range(m):
            acc = 0.0
            for s in range(1, nsig):
                acc += sig[SZ, s, a]
            vecs[VZHAT, a] = wm0 * sig[SZ, 0, a] + wi * acc
        for s in range(nsig):  # measurement deviations, in place
            for a in range(m):
                sig[SZ, s, a] -= vecs[VZHAT, a]
        for a in range(m):
            ca = int(vecs[VIDX, a])
            for b in range(a + 1):
                acc = 0.0
                for s in range(1, nsig):
                    acc += sig[SZ, s, a] * sig[SZ, s, b]
                acc = wi * acc + wc0 * sig[SZ, 0, a] * sig[SZ, 0, b] + R[ca, int(vecs[VIDX, b])]
                mats[MS, a, b] = acc
                mats[MS, b, a] = acc
            # the redrawn points deviate from x by +-gamma L[:, c] (the centre by 0), so
            # Pxz = Wi gamma sum_c L[:, c] (Z[1 + c] - Z[1 + n + c])
            for i in range(n):
                acc = 0.0
                for c in range(i + 1):
                    acc += mats[ML, i, c] * (sig[SZ, 1 + c, a] - sig[SZ, 1 + n + c, a])
                mats[MPXZ, i, a] = wi * gamma * acc
        ok, rep = _chol_repaired(mats, MS, MLS, m)
        if rep:
            flags |= FLAG_REPAIRED
        if not ok:
            return _diverged(x, P, vecs, mats, flags)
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
        _gain(mats, n, m)
        # against an end stop the unknowns are held (the data there do not tell them); at a
        # payload step the forces and the wear
        if n > N and model == CRANE and at_stop(x, bnd):
            correct(x, P, mats, vecs, n, m, N)
        elif hold_nis > 0.0 and aug[A_MP] >= 0 and (raised or nis > hold_nis * m):
            correct_holding(x, P, mats, vecs, n, m, aug)
        else:
            correct(x, P, mats, vecs, n, m, n)
    if model == CRANE:
        r = end_stops(x[0], x[1], x[2], x[3], bnd)
        x[0], x[1], x[2], x[3] = r[0], r[1], r[2], r[3]
    if not _finite(x, P):
        return _diverged(x, P, vecs, mats, flags)
    return flags, nis


@kernel
def ukf_run(model, x, P, u_hold, u_now, z, mask, dt, p, Q, R, w, bnd, method, aug, sig, mats,
            vecs, mon, mcfg, out_x, out_p, out_aug, out_innov, out_nis, out_derived,
            out_flags):
    """Run k steps (k = z.shape[0]) in one loop, state in place; for whole files and batches.

    u_hold[k]: inputs held over the interval ending at sample k; u_now[k]: the inputs at sample
    k (for derived outputs); dt[k] (s); outputs per step: the crane's state (k, 4) and its
    covariance (k, 4, 4), the augmented unknowns' estimates and variances (k, 2, NA, in SI;
    NaN where not estimated), innovation, NIS, derived outputs (crane model only) and flags;
    mon, mcfg: the consistency monitor's and the payload-step detector's state and settings
    (see monitor, follow_payload_step; the payload's reported variance adds
    mcfg[MC_PAYLOAD_VAR]). The covariance
    out_p reports adds consider_variance (at the step's held inputs, as ukf_sample). The geometry
    computed for step k's derived outputs is step k + 1's centre sigma point's.
    """
    # every array the steps take, and every row view of them, without its reference count
    # (jit.borrow: the caller holds them for the call)
    (x, P, u_hold, u_now, z, mask, dt, p, Q, R, w, bnd, aug, sig, mats, vecs, mon, mcfg, out_x,
     out_p, out_aug, out_innov, out_nis, out_derived, out_flags) = borrow((
        x, P, u_hold, u_now, z, mask, dt, p, Q, R, w, bnd, aug, sig, mats, vecs, mon, mcfg, out_x,
        out_p, out_aug, out_innov, out_nis, out_derived, out_flags))
    for k in range(z.shape[0]):
        flags, nis = ukf_step(model, x, P, u_hold[k], z[k], mask[k], dt[k], p, Q, R, w, bnd,
                              method, aug, sig, mats, vecs, out_innov, k,
                              model == CRANE and k > 0, mcfg[MC_HOLD_NIS],
                              mon[MON_STEP + 1] != 0.0)
        if flags & FLAG_DIVERGED == 0:
            flags |= monitor(mon, mcfg, nis, mask[k], dt[k], P)
            follow_payload_step(mon, mcfg, nis, mask[k], dt[k], P, aug)
        out_flags[k] = flags
        out_nis[k] = nis
        for i in range(N):
            out_x[k, i] = x[i]
            for j in range(N):
                out_p[k, i, j] = P[i, j]
        for a in range(NA):
            j = aug[a]
            out_aug[k, 0, a] = x[j] * AUG_UNIT[a] if j >= 0 else math.nan
            out_aug[k, 1, a] = P[j, j] * AUG_UNIT[a] ** 2 if j >= 0 else math.nan
        if aug[A_MP] >= 0:  # the payload's consider term (observers.augment)
            out_aug[k, 1, A_MP] += mcfg[MC_PAYLOAD_VAR]
        if model == CRANE:
            centre_geometry(x, p, vecs)
            derived_centre(x, u_now[k], p, vecs, out_derived[k])
            report_doubt(vecs[VG1, 0], vecs[VG1, 1], vecs[VG2, 0], vecs[VG2, 1], x, P,
                         u_hold[k], p, aug, mcfg, bnd, mon, dt[k], out_p[k])
            for j in range(2):  # a gyro bias's report with what report_doubt left of it
                out_aug[k, 1, A_B1 + j] += mon[MON_LIFT + j]


@kernel
def ukf_sample(model, x, P, u, z, mask, dt, p, Q, R, w, bnd, method, aug, sig, mats, vecs,
               innov, mon, mcfg, x4, p4):
    """ukf_step, the consistency monitor and the payload-step detector on the whole
    (augmented) state x, P, as ukf_run steps, then the crane's part copied into x4 (4,) and p4
    (4, 4): the live per-sample call, whose estimate the loop reads from x4 and p4."""
    (x, P, u, z, mask, p, Q, R, w, bnd, aug, sig, mats, vecs, innov, mon, mcfg, x4,
     p4) = borrow((x, P, u, z, mask, p, Q, R, w, bnd, aug, sig, mats, vecs, innov, mon, mcfg,
                   x4, p4))  # see ukf_run
    flags, nis = ukf_step(model, x, P, u, z, mask, dt, p, Q, R, w, bnd, method, aug, sig, mats,
                          vecs, innov, 0, False, mcfg[MC_HOLD_NIS], mon[MON_STEP + 1] != 0.0)
    if flags & FLAG_DIVERGED == 0:
        flags |= monitor(mon, mcfg, nis, mask, dt, P)
        follow_payload_step(mon, mcfg, nis, mask, dt, P, aug)
    for i in range(N):
        x4[i] = x[i]
        for j in range(N):
            p4[i, j] = P[i, j]
    if model == CRANE and (mcfg[MC_TAU1] > 0.0 or mcfg[MC_TAU2] > 0.0):  # the trig only then
        report_doubt(math.cos(x[0]), math.sin(x[0]), math.cos(x[2]), math.sin(x[2]), x, P, u,
                     p, aug, mcfg, bnd, mon, dt, p4)
    else:  # both angles measured: no bias left unresolved (as ukf_run's report_doubt says)
        mon[MON_LIFT] = mon[MON_LIFT + 1] = 0.0
    return flags, nis
