"""SIR particle filter kernels on the observer's crane model (or a linear test model).

Symbols: N particles, X (N, 4) their states, A (N, NA) or (N, 0) their augmented unknowns
(kernels.pf_unknowns; observers.augment.NAMES, in SI: the lumped cylinder forces, the
payload, the gyro biases; a column the sensor set cannot observe has no spread and stays at
zero, which changes nothing, to the bit; with (N, 0) the filter is the crane's 4 states
alone, as the CUDA library runs it), G (N, 8) their geometry at the current angles
[cos th1, sin th1, s1, J1, cos th2, sin th2, s2, J2] (shared by the next step's dynamics and
this step's measurement; the cosines and sines are carried from step to step by small
rotations, see rotate), lw (N,) log weights up to a common offset lwc (the log weight of
particle i is lw[i] - lwc), e (N,) = exp(lw - max lw) the unnormalised weights, qsd (4,) process
noise as sqrt of a spectral density (the per-step standard deviation is qsd sqrt(dt)), sd
this step's noise standard deviations (pf_unknowns.process_sd), rinv (4,)
inverse measurement variances, bnd the joint bounds (as for the UKF).

One step: propagate every particle (model step + Gaussian process noise + end stops); add the
Gaussian log-likelihood of the present channels; normalise with log-sum-exp; estimate as the
weighted mean and covariance; resample when the effective sample size falls below a threshold
(or always), then optionally roughen (Gordon et al.: a jitter of K (max - min) N^-1/4 per
component, added with the next step's process noise, in the same draw, so that the geometry
is computed once and the generator called once).
A weight collapse (the best particle's weighted likelihood under exp's range, e^-745: every
likelihood would underflow) is recovered from by redrawing the measured states of every
particle around the measurement, and flagged.

Work is done in fixed blocks of BLOCK particles, whatever the number of threads: each block
writes its partial sums into its own row of blk, and rows are combined serially in block
order. So the result is bit-identical with 1 or many threads, and the random numbers (Philox
keyed by seed, step, particle, stream) do not depend on who draws them either.

Rows of blk: see the B_* column indices below. Sums are shifted (the measurement for the
predicted-measurement moments, the last estimate for the state moments) to avoid cancellation.
"""

import math

import numpy as np

from appliance.core.jit import inline_kernel, standalone_kernel
from observers.kernels.pf_unknowns import (  # noqa: F401 (the unknowns' layout, re-exported)
    A_B1,
    A_B2,
    A_F1,
    A_F2,
    A_MP,
    FS_AUG,
    FS_GAIN,
    FS_MON,
    FS_PAYR,
    FS_PB,
    FS_WIDEN,
    NA,
    NFS,
    NQA,
    advance_unknowns,
    draw_unknowns,
    learn_biases,
    loads,
    payload_inertia,
    process_sd,
    rb_finish,
    rb_prepare,
)
from observers.kernels.philox import (
    STREAM_PRIOR,
    STREAM_PROCESS,
    STREAM_RECOVER,
    draw,
    normal,
)
from observers.kernels.resample import (
    B_OFFSET,
    B_SCALE,
    B_TOTAL,
    block_range,
    systematic_end,
    systematic_start,
)
from observers.model import layout as L
from observers.model.dynamics import (
    CRANE,
    EULER,
    deriv_folded,
    end_stops,
    observe,
    propagate,
    stop_hold,
)
from observers.model.geometry import lift_angle, lift_length_cs, tilt_angle, tilt_length_cs

N = 4
NG = 8
G_C1, G_S1, G_L1, G_J1, G_C2, G_S2, G_L2, G_J2 = range(NG)
FLAG_DIVERGED, FLAG_PREDICT_ONLY, FLAG_RESAMPLED, FLAG_RECOVERED = 2, 4, 8, 16
#: below this the weighted likelihood of every particle underflows a double
LOG_TINY = -745.0
#: a collapse's redraw spreads a rate no gyro measures by this share of the rate bound: a
#: collapsed cloud may hold one wrong rate, which a redraw of the angles alone would keep
RECOVER_RATE_SPREAD = 0.05
# blk columns after the resampling ones (B_TOTAL, B_OFFSET, B_SCALE): the partial sums
B_MAX = 3          # largest log weight of the block (its weights are relative to it)
B_PW = 4           # sum of prior weights
B_PD = 5           # 4: sum w d_c, d = h(x) - z
B_PDD = 9          # 10: sum w d_a d_b, packed lower triangle
B_E2 = 19          # sum e^2 (B_TOTAL holds sum e)
B_EX = 20          # 4: sum e dx, dx = x - shift
B_EXX = 24         # 10: sum e dx_i dx_j, packed
B_AX = 34          # NA: sum e da, da = a - shift (the augmented unknowns)
B_AXX = 39         # NA: sum e da^2 (their variances only: what a report shows)
B_MOM_END = 44     # the moments are columns B_E2 .. B_MOM_END - 1
B_MIN = 44         # N + 1: the crane's states' minima, then the payload's (for roughening)
B_MAXX = 49        # N + 1: their maxima
NB_COLS = 54


@inline_kernel
def tri(i, j):
    """Packed index of (i, j), j <= i, in a lower triangle."""
    return i * (i + 1) // 2 + j


@inline_kernel
def constrain(th1, om1, th2, om2, bnd):
    """End stops on the angles, and the rates bounded by bnd[4] (dynamics.end_stops): without
    measurements the open-loop model would fling some particles to any speed."""
    return end_stops(th1, om1, th2, om2, bnd)


@inline_kernel
def set_geometry(i, X, G, p):
    """G[i] from the angles of particle i."""
    c1, s1 = math.cos(X[i, 0]), math.sin(X[i, 0])
    c2, s2 = math.cos(X[i, 2]), math.sin(X[i, 2])
    store_geometry(i, G, c1, s1, c2, s2, p)


@inline_kernel
def store_geometry(i, G, c1, s1, c2, s2, p):
    l1, j1 = lift_length_cs(c1, s1, p)
    l2, j2 = tilt_length_cs(c2, s2, p)
    G[i, G_C1], G[i, G_S1], G[i, G_L1], G[i, G_J1] = c1, s1, l1, j1
    G[i, G_C2], G[i, G_S2], G[i, G_L2], G[i, G_J2] = c2, s2, l2, j2


#: largest angle step turned by rotation instead of cos and sin: the truncated cos d is
#: d^6 / 720 < 1.4e-15 too long there, which the renormalisation takes out, leaving a phase
#: error below 1e-16 per step
ROTATE_MAX = 1e-2


@inline_kernel
def rotate(c, s, d, theta):
    """cos and sin of theta = (angle of (c, s)) + d: for a small step d, (c, s) turned by the
    Taylor series of cos d and sin d and renormalised (one Newton step keeps |(c, s)| = 1 to
    rounding, so no error builds up in the norm); else cos and sin of theta afresh."""
    if abs(d) > ROTATE_MAX:
        return math.cos(theta), math.sin(theta)
    d2 = d * d
    cd = 1.0 - d2 * (0.5 - d2 * (1.0 / 24.0))
    sd = d * (1.0 - d2 * (1.0 / 6.0 - d2 * (1.0 / 120.0)))
    cn, sn = c * cd - s * sd, s * cd + c * sd
    g = 1.5 - 0.5 * (cn * cn + sn * sn)
    return cn * g, sn * g


@inline_kernel
def advance(model, i, X, G, A, u, dt, p, sd, fs, bnd, method, seed, step, qa, fold):
    """Propagate particle i over dt: model step (with its unknowns, if any; fold: the jib
    folded with the payload's last estimate, dynamics.fold_payload; a joint on its stop held:
    dynamics.solve_held, stop_hold), process noise with the roughening jitter left
    by the last resampling (sd: see pf_unknowns.process_sd), end stops and rate bounds
    (crane); then its unknowns' random walks and jumps."""
    th1, om1, th2, om2 = X[i, 0], X[i, 1], X[i, 2], X[i, 3]
    d1, d2, mp, mpi = loads(i, A, fs, p)
    if model == CRANE and method == EULER:
        d = deriv_folded(G[i, G_C1], G[i, G_S1], G[i, G_J1], G[i, G_C2], G[i, G_S2],
                         G[i, G_J2], om1, om2, u[0], u[1], u[2], u[3], p, d1, d2, mp, mpi, fold,
                         th1, th2, bnd)
        th1, om1, th2, om2 = th1 + dt * d[0], om1 + dt * d[1], th2 + dt * d[2], om2 + dt * d[3]
    else:
        th1, om1, th2, om2 = propagate(model, th1, om1, th2, om2, u, dt, p, method, d1, d2,
                                       mp, mpi)
        if model == CRANE:
            om1, om2 = stop_hold(X[i, 0], X[i, 1], X[i, 2], X[i, 3], om1, om2, bnd)
    r = draw(seed, step, i, STREAM_PROCESS)
    # one word per state component; a component without noise costs nothing
    if sd[0] > 0.0:
        th1 += sd[0] * normal(r[0])
    if sd[1] > 0.0:
        om1 += sd[1] * normal(r[1])
    if sd[2] > 0.0:
        th2 += sd[2] * normal(r[2])
    if sd[3] > 0.0:
        om2 += sd[3] * normal(r[3])
    if model == CRANE:
        th1, om1, th2, om2 = constrain(th1, om1, th2, om2, bnd)
        # the geometry at the new angles, from the old by a small rotation: no cos or sin
        c1, s1 = rotate(G[i, G_C1], G[i, G_S1], th1 - X[i, 0], th1)
        c2, s2 = rotate(G[i, G_C2], G[i, G_S2], th2 - X[i, 2], th2)
        store_geometry(i, G, c1, s1, c2, s2, p)
    X[i, 0], X[i, 1], X[i, 2], X[i, 3] = th1, om1, th2, om2
    if A.shape[1] > 0:
        advance_unknowns(i, A, qa, sd, fs, dt, p, seed, step)


@inline_kernel
def residuals(model, i, X, G, A, z, mask, p, rinv):
    """d = h(x_i) - z on the present channels (0 elsewhere) and the log-likelihood; a gyro
    reads its rate plus the particle's bias of it, where there are unknowns (rinv then holds
    the reading's variance plus the bias's conditional one: see rb_prepare)."""
    if model == CRANE:
        h0, h1, h2 = G[i, G_L1], G[i, G_L2], X[i, 1]
        h3 = X[i, 1] + X[i, 3]
        if A.shape[1] > 0:
            h2 += A[i, A_B1]
            h3 += A[i, A_B2]
    else:
        h0 = observe(model, X[i, 0], X[i, 1], X[i, 2], X[i, 3], 0, p)
        h1 = observe(model, X[i, 0], X[i, 1], X[i, 2], X[i, 3], 1, p)
        h2 = observe(model, X[i, 0], X[i, 1], X[i, 2], X[i, 3], 2, p)
        h3 = observe(model, X[i, 0], X[i, 1], X[i, 2], X[i, 3], 3, p)
    d0 = h0 - z[0] if mask[0] else 0.0
    d1 = h1 - z[1] if mask[1] else 0.0
    d2 = h2 - z[2] if mask[2] else 0.0
    d3 = h3 - z[3] if mask[3] else 0.0
    ll = -0.5 * (d0 * d0 * rinv[0] + d1 * d1 * rinv[1] + d2 * d2 * rinv[2] + d3 * d3 * rinv[3])
    return d0, d1, d2, d3, ll


@inline_kernel
def weigh_block(model, b, X, G, A, lw, fs, ew, cs, blk, u, z, mask, dt, p, sd, qa, rinv, bnd,
                method, seed, step, fold):
    """Block b: propagate, add the log-likelihoods, prior-weighted measurement sums; then,
    while the block is in cache, its weights relative to its own largest and their moments."""
    lo, hi = block_range(b, X.shape[0])
    lwc = fs[0]
    wscale = blk[b, B_SCALE] * fs[9]  # last step's weights: ew * block scale / total
    for c in range(B_PW, B_PDD + 10):
        blk[b, c] = 0.0
    mx = -math.inf
    for i in range(lo, hi):
        if dt > 0.0:
            advance(model, i, X, G, A, u, dt, p, sd, fs, bnd, method, seed, step, qa, fold)
        d0, d1, d2, d3, ll = residuals(model, i, X, G, A, z, mask, p, rinv)
        if A.shape[1] > 0:  # each particle's bias given its trajectory (see the module note)
            learn_biases(i, A, fs, qa, d2, d3)
        lp = lw[i] - lwc
        if math.isfinite(ll) and lp > -math.inf:
            w = ew[i] * wscale  # = exp(lp), without the exp
            d = (d0, d1, d2, d3)
            blk[b, B_PW] += w
            for a in range(4):
                blk[b, B_PD + a] += w * d[a]
                for c in range(a + 1):
                    blk[b, B_PDD + tri(a, c)] += w * d[a] * d[c]
            lw[i] = lp + ll
        else:
            lw[i] = -math.inf
        mx = max(mx, lw[i])
    block_moments(b, X, A, lw, mx, fs, ew, cs, blk)


@standalone_kernel
def recover_block(model, b, X, G, A, lw, fs, ew, cs, blk, z, mask, p, rinv, bnd, seed, step):
    """After a weight collapse: redraw each particle's measured states around the measurement
    (angles through the inverse geometry; a rate from its gyro less the particle's bias),
    spread the unmeasured rates (RECOVER_RATE_SPREAD), and weigh afresh (uniform prior)."""
    lo, hi = block_range(b, X.shape[0])
    mx = -math.inf
    for i in range(lo, hi):
        r = draw(seed, step, i, STREAM_RECOVER)
        n0, n1, n2, n3 = normal(r[0]), normal(r[1]), normal(r[2]), normal(r[3])
        if model == CRANE:
            if mask[L.S1]:
                t = lift_angle(z[L.S1] + n0 / math.sqrt(rinv[L.S1]), p)
                if math.isfinite(t):
                    X[i, 0] = t
            if mask[L.S2]:
                t = tilt_angle(z[L.S2] + n1 / math.sqrt(rinv[L.S2]), p)
                if math.isfinite(t):
                    X[i, 2] = t
            b1, b2 = (A[i, A_B1], A[i, A_B2]) if A.shape[1] > 0 else (0.0, 0.0)
            if mask[L.GYRO1]:
                X[i, 1] = z[L.GYRO1] + n2 / math.sqrt(rinv[L.GYRO1]) - b1
            else:
                X[i, 1] += RECOVER_RATE_SPREAD * bnd[4] * n2
            if mask[L.GYRO2]:
                X[i, 3] = z[L.GYRO2] + n3 / math.sqrt(rinv[L.GYRO2]) - X[i, 1] - b2
            else:
                X[i, 3] += RECOVER_RATE_SPREAD * bnd[4] * n3
            r4 = constrain(X[i, 0], X[i, 1], X[i, 2], X[i, 3], bnd)
            X[i, 0], X[i, 1], X[i, 2], X[i, 3] = r4
            set_geometry(i, X, G, p)
        ll = residuals(model, i, X, G, A, z, mask, p, rinv)[4]
        lw[i] = ll if math.isfinite(ll) else -math.inf
        mx = max(mx, lw[i])
    block_moments(b, X, A, lw, mx, fs, ew, cs, blk)


@inline_kernel
def block_moments(b, X, A, lw, mx, fs, ew, cs, blk):
    """e = exp(lw - mx) over block b (mx its largest log weight), the running sum, and the
    moments shifted by the last estimate fs[1:5] (the unknowns' by fs[FS_AUG:]); a block
    with no finite weight sums to 0."""
    lo, hi = block_range(b, X.shape[0])
    for c in range(B_E2, B_MOM_END):
        blk[b, c] = 0.0
    blk[b, B_MAX] = mx
    acc = 0.0
    for i in range(lo, hi):
        e = math.exp(lw[i] - mx) if mx > -math.inf else 0.0
        ew[i] = e
        acc += e
        cs[i] = acc
        if e > 0.0:
            blk[b, B_E2] += e * e
            dx = (X[i, 0] - fs[1], X[i, 1] - fs[2], X[i, 2] - fs[3], X[i, 3] - fs[4])
            for a in range(N):
                blk[b, B_EX + a] += e * dx[a]
                for c in range(a + 1):
                    blk[b, B_EXX + tri(a, c)] += e * dx[a] * dx[c]
            for a in range(A.shape[1]):
                da = A[i, a] - fs[FS_AUG + a]
                blk[b, B_AX + a] += e * da
                blk[b, B_AXX + a] += e * da * da
    blk[b, B_TOTAL] = acc


@inline_kernel
def copy_particle(i, j, X, G, A, Xn, Gn, An, lw, ew, blk, b):
    """Offspring j = particle i, into the other buffer (Xn, Gn, An), with equal weight; block
    b keeps the ranges of the crane's states and the payload it copied (for roughening)."""
    for c in range(N):
        v = X[i, c]
        Xn[j, c] = v
        blk[b, B_MIN + c] = min(blk[b, B_MIN + c], v)
        blk[b, B_MAXX + c] = max(blk[b, B_MAXX + c], v)
    for c in range(A.shape[1]):
        An[j, c] = A[i, c]
    if A.shape[1] > 0:
        blk[b, B_MIN + N] = min(blk[b, B_MIN + N], A[i, A_MP])
        blk[b, B_MAXX + N] = max(blk[b, B_MAXX + N], A[i, A_MP])
    for c in range(NG):
        Gn[j, c] = G[i, c]
    lw[j] = 0.0
    ew[j] = 1.0


@inline_kernel
def clear_ranges(b, blk):
    for c in range(N + 1):
        blk[b, B_MIN + c] = math.inf
        blk[b, B_MAXX + c] = -math.inf


@inline_kernel
def systematic_copy_block(b, cs, blk, total, u0, X, G, A, Xn, Gn, An, lw, ew):
    """Systematic resampling of block b's particles straight into the other buffer: each
    particle writes its own offspring range, so blocks never write the same rows."""
    n = X.shape[0]
    lo, hi = block_range(b, n)
    clear_ranges(b, blk)
    off, sc, scale = blk[b, B_OFFSET], blk[b, B_SCALE], n / total
    j_lo = systematic_start(b, blk, total, u0, n)
    for i in range(lo, hi):
        j_hi = systematic_end(i, n, off, sc, cs, scale, u0)
        for j in range(j_lo, j_hi):
            copy_particle(i, j, X, G, A, Xn, Gn, An, lw, ew, blk, b)
        j_lo = max(j_lo, j_hi)


@inline_kernel
def gather_block(b, idx, X, G, A, Xn, Gn, An, lw, ew, blk):
    """Offspring of block b (parents in idx) into the other buffer."""
    lo, hi = block_range(b, X.shape[0])
    clear_ranges(b, blk)
    for j in range(lo, hi):
        copy_particle(idx[j], j, X, G, A, Xn, Gn, An, lw, ew, blk, b)


@standalone_kernel
def prior_block(model, b, X, G, lw, ew, blk, x0, sd0, p, bnd, seed):
    """Particles of block b drawn from N(x0, diag(sd0^2)), equal weights (step 0's stream)."""
    lo, hi = block_range(b, X.shape[0])
    zero = np.uint64(0)
    for i in range(lo, hi):
        r = draw(seed, zero, i, STREAM_PRIOR)
        n0, n1, n2, n3 = normal(r[0]), normal(r[1]), normal(r[2]), normal(r[3])
        th1, om1 = x0[0] + sd0[0] * n0, x0[1] + sd0[1] * n1
        th2, om2 = x0[2] + sd0[2] * n2, x0[3] + sd0[3] * n3
        if model == CRANE:
            th1, om1, th2, om2 = constrain(th1, om1, th2, om2, bnd)
        X[i, 0], X[i, 1], X[i, 2], X[i, 3] = th1, om1, th2, om2
        if model == CRANE:
            set_geometry(i, X, G, p)
        lw[i] = 0.0
        ew[i] = 1.0
    blk[b, B_SCALE] = 1.0
