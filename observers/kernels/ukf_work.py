"""The UKF's work arrays and the small linear algebra on them: Cholesky with repair and
triangular solves, in place, on n x n and smaller blocks (n <= NMAX states).

Work arrays (caller-owned, no allocation per step), sized for the largest state: sig
(3, NSIG, NMAX) = X, XF, Z (sigma points, propagated points, their measurements); mats
(6, NMAX, NMAX) = L, S, L_S, Pxz, K, P backup; vecs (NV, NMAX) = x backup, zhat, y, S^-1 y, a
row of K, the present channels' indices, the geometry at the estimate's angles, the bounds on
a stop and the states an update holds.

The state is the crane's 4 (theta1, omega1, theta2, omega2) and, augmented, up to 7 unknowns
after them: the lumped forces on the cylinders, the payload, the gyro biases and the
cylinders' wear (their friction's scale beyond the nominal). ``aug`` (NA,)
holds each one's index in the state, -1 where it is not estimated.
"""

import math

from appliance.core.jit import kernel

N = 4
#: the augmented unknowns, in the order of ``aug``: lumped force on cylinder 1 and 2 (N),
#: payload at the tip (kg), gyro1 and gyro2 bias (rad/s), the wear of cylinder 1 and 2 (its
#: friction is the nominal times 1 + wear)
A_F1, A_F2, A_MP, A_B1, A_B2, A_W1, A_W2 = range(7)
NA = 7
#: the unit each is estimated in (kN, 100 kg, mrad/s, 1): variances of order one beside the
#: angles', so that the covariance's small entries survive its updates in float64 (in SI,
#: a force's 1e6 N^2 beside a bias's 1e-10 rad^2/s^2 loses them)
AUG_UNIT = (1e3, 1e3, 1e2, 1e-3, 1e-3, 1.0, 1.0)
NMAX = N + NA
NSIG = 2 * NMAX + 1
FLAG_REPAIRED, FLAG_DIVERGED, FLAG_PREDICT_ONLY = 1, 2, 4
#: work arrays: sig (3, NSIG, NMAX) = X, XF, Z; mats (6, NMAX, NMAX); vecs (NV, NMAX)
SX, SXF, SZ = 0, 1, 2
ML, MS, MLS, MPXZ, MK, MPB = 0, 1, 2, 3, 4, 5
VX0, VZHAT, VY, VSY, VROW, VIDX = 0, 1, 2, 3, 4, 5
#: the geometry at the estimate's angles, [cos, sin, cylinder length, moment arm] of theta1
#: (row VG1) and theta2 (row VG2), see centre_geometry
VG1, VG2 = 6, 7
#: the joint bounds of a step whose estimate is on a stop (on_stop_bounds)
VB = 8
#: which states an update holds (correct_holding: 1.0 held, 0.0 corrected)
VHOLD = 9
NV = 10
#: an angle within this of its range's end (rad) is at a stroke's end stop (at_stop): a boom
#: chattering against a stiff stop (1e9 N/m, the twin's is 1e7) moved 2 mrad in and out
#: about it, and with 2 mrad taught the unknowns its impacts; the approach at 0.18 rad/s
#: crosses 5 mrad in 28 ms
STOP_REACH = 5e-3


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
def at_stop(x, bnd):
    """Whether x's angles are at or past a stroke's nominal end (within STOP_REACH; bnd: the
    joint bounds, start.joint_bounds, the nominal ends from bnd[5]): against a stop the crane
    is held by a force the model does not have (a cylinder driven into its end, the boom's
    weight on it: the twin's boom chattered there at 15 Hz with a 400 kg log), so the data
    there tell nothing of the unknowns."""
    return _lift_at_stop(x, bnd) or x[2] <= bnd[7] + STOP_REACH or x[2] >= bnd[8] - STOP_REACH


@kernel
def _lift_at_stop(x, bnd):
    return x[0] <= bnd[5] + STOP_REACH or x[0] >= bnd[6] - STOP_REACH


#: an estimate whose angle's own variance is below this (rad^2) knows it is on its stop: the
#: end stops' slack a gyro's evidence allows is taken then (on_stop_bounds), not while the
#: angle is as wide as at a start from the torque balance (0.3 rad)
ON_STOP_VAR = 0.03 ** 2


@kernel
def on_stop_bounds(x, P, bnd, vecs):
    """Whether this step takes the end stops for an estimate on its stop (bnd[9:13], see
    start.joint_bounds: the slack where the joint's gyro is measured though its cylinder is
    not), written with the rest of bnd into vecs[VB]: a gyro sees a boom go on past the
    nominal end (a stop that gives under load), which an estimate held at the nominal end
    puts into the other states."""
    if bnd.shape[0] < 13:
        return False
    lift = (_lift_at_stop(x, bnd) and P[0, 0] < ON_STOP_VAR
            and (bnd[9] != bnd[0] or bnd[10] != bnd[1]))
    tilt = x[2] >= bnd[8] - STOP_REACH and P[2, 2] < ON_STOP_VAR and bnd[12] != bnd[3]
    if not (lift or tilt):
        return False
    for i in range(9):
        vecs[VB, i] = bnd[i]
    if lift:
        vecs[VB, 0], vecs[VB, 1] = bnd[9], bnd[10]
    if tilt:
        vecs[VB, 3] = bnd[12]
    return True


@kernel
def correct(x, P, mats, vecs, n, m, nk):
    """x += K y, P -= K S K^T (= K Pxz^T) with the gain mats[MK], the innovation vecs[VY] and
    Pxz mats[MPXZ], for the first nk states; the states after them (n: none) are held, as
    in Schmidt's consider update: their gain rows taken as zero, so their covariance with
    the corrected states becomes P - Pxz K^T and their own stays. With nk = n, the plain
    update to the bit."""
    for i in range(nk):
        acc = 0.0
        for a in range(m):
            acc += mats[MK, i, a] * vecs[VY, a]
        x[i] += acc
    for i in range(nk):  # the plain rows (all of them with nothing held)
        for j in range(i + 1):
            acc = 0.0
            for a in range(m):
                acc += mats[MK, i, a] * mats[MPXZ, j, a]
            P[i, j] -= acc
            P[j, i] = P[i, j]
    for i in range(nk, n):  # a held state: its covariance with the corrected ones
        for j in range(nk):
            acc = 0.0
            for a in range(m):
                acc += mats[MPXZ, i, a] * mats[MK, j, a]
            P[i, j] -= acc
            P[j, i] = P[i, j]


@kernel
def correct_holding(x, P, mats, vecs, n, m, aug):
    """correct with the lumped forces and the wears held (Schmidt's consider update, as
    correct's held states: their gain rows taken as zero), the crane's states, the payload and
    the gyro biases corrected: a log gripped or let go. Its first innovations are far larger
    than the model's errors, and through their covariance with the payload the forces and the
    wear took a share of them that they kept for seconds (a worn, perturbed crane's grip: the
    lift's force 0.5 to -3.1 kN, its wear 1.4 to 6.9, the payload 23 kg short 4 s later). The held
    states' own variances stay, their covariances with the corrected ones become P - Pxz K^T,
    so P stays symmetric."""
    for i in range(n):
        vecs[VHOLD, i] = 0.0
    for a in (A_F1, A_F2, A_W1, A_W2):
        if aug[a] >= 0:
            vecs[VHOLD, aug[a]] = 1.0
    for i in range(n):
        if vecs[VHOLD, i] == 0.0:
            acc = 0.0
            for a in range(m):
                acc += mats[MK, i, a] * vecs[VY, a]
            x[i] += acc
    for i in range(n):
        for j in range(i + 1):
            held_i, held_j = vecs[VHOLD, i] != 0.0, vecs[VHOLD, j] != 0.0
            if held_i and held_j:
                continue
            acc = 0.0  # the corrected one's gain row against the other's Pxz row
            c, o = (j, i) if held_i else (i, j)
            for a in range(m):
                acc += mats[MK, c, a] * mats[MPXZ, o, a]
            P[i, j] -= acc
            P[j, i] = P[i, j]
