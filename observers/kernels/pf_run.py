"""The particle filter's step loop, parallel over blocks of particles (numba prange).

Each block's work and the serial combination of the blocks' sums do not depend on which thread
ran a block, so any number of threads gives the same bits. The observer runs it on one thread
("serial") or on all ("parallel"), whichever is faster for its N (see observers.pf). One thread
of this kernel is also faster than the same loops compiled without numba's parallel pipeline
(measured: 170 against 250 ns per particle-step), so there is no separate serial build.

Work arrays (owned by the caller): XX (2, N, 4), AA (2, N, NA) or (2, N, 0) and GG (2, N, 8), two
buffers of particle states, augmented unknowns and geometry (resampling copies from one into the
other; st[4] says which holds the set), lw, ew, cs (N,), idx (N,) int64, blk (nb + 1, NB_COLS) with
nb = ceil(N / BLOCK) (the last row holds the combined sums), wk (29,) scratch (wk[18:22] the
readings' effective inverse variances, wk[22:29] the step's noise: kernels.pf_unknowns.process_sd),
st (5,) int64 = [step, resamples, recoveries, divergences, current buffer], fs (NFS,) = [lwc, last
estimate (4), pending roughening jitter (4), 1 / the last total weight, the unknowns' last estimate
(NA), the payload's pending jitter, the gyro biases' conditional variances (2) and gains (2), the
seconds and the integral of the consider variance each bias has been learnt with its angle
unmeasured (2 + 2), the consistency monitor's state (2) and widening (4), the smoothed consider
variance of each angle (2), the payload-step detector's state (2)] (kernels.pf_unknowns' FS_*; the
unknowns' entries unused where AA has no columns).
"""

import math

import numba
import numpy as np

from appliance.core.jit import borrow, parallel_kernel, standalone_kernel
from observers.kernels.mismatch import (
    FLAG_MISMATCH,
    MC_PAYLOAD_VAR,
    MC_TAU1,
    MC_TAU2,
    mismatch_widening,
)
from observers.kernels.pf import (
    A_B1,
    A_MP,
    B_AX,
    B_AXX,
    B_E2,
    B_EX,
    B_EXX,
    B_MAX,
    B_MAXX,
    B_MIN,
    B_MOM_END,
    B_PD,
    B_PDD,
    B_PW,
    FLAG_DIVERGED,
    FLAG_PREDICT_ONLY,
    FLAG_RECOVERED,
    FLAG_RESAMPLED,
    FS_AUG,
    FS_MON,
    FS_PAYR,
    FS_PB,
    FS_WIDEN,
    LOG_TINY,
    block_moments,
    draw_unknowns,
    gather_block,
    payload_inertia,
    prior_block,
    process_sd,
    rb_finish,
    rb_prepare,
    recover_block,
    systematic_copy_block,
    tri,
    weigh_block,
)
from observers.kernels.pf_unknowns import (
    forces_carried,
    report_consider,
    report_unresolved_biases,
    watch_payload_step,
)
from observers.kernels.philox import STREAM_RESAMPLE, draw, uniform
from observers.kernels.resample import (
    B_SCALE,
    BLOCK,
    RESIDUAL,
    SYSTEMATIC,
    block_count,
    block_offsets,
    combine,
    stratified_walk,
)
from observers.model.dynamics import CRANE, derived, fold_payload


@standalone_kernel
def scale_blocks(blk, nb):
    """Put every block's weights on the scale of the largest log weight L (returned): the
    block scales exp(m_b - L), and row nb = the scaled sums of e^2 and the moments."""
    mx = -math.inf
    for b in range(nb):
        mx = max(mx, blk[b, B_MAX])
    for b in range(nb):
        blk[b, B_SCALE] = math.exp(blk[b, B_MAX] - mx) if blk[b, B_MAX] > -math.inf else 0.0
    for c in range(B_E2, B_MOM_END):
        acc = 0.0
        for b in range(nb):
            sc = blk[b, B_SCALE]
            acc += blk[b, c] * (sc * sc if c == B_E2 else sc)
        blk[nb, c] = acc
    return mx


@standalone_kernel
def innovation_nis(blk, nb, z, mask, rinv, wk, out_innov, k):
    """Innovation z - E[h] over the prior weights and NIS with S = Cov[h] + R (present
    channels); absent channels get NaN and drop out of S (identity rows, zero innovation)."""
    pw = blk[nb, B_PW]
    m = 0
    for a in range(4):
        wk[a] = blk[nb, B_PD + a] / pw if mask[a] else 0.0
        out_innov[k, a] = -wk[a] if mask[a] else math.nan
        m += 1 if mask[a] else 0
    if m == 0 or not pw > 0.0:
        return math.nan
    for a in range(4):  # S (packed in wk[4:14]), then its Cholesky factor in place
        for c in range(a + 1):
            if mask[a] and mask[c]:
                s = blk[nb, B_PDD + tri(a, c)] / pw - wk[a] * wk[c]
                if a == c:
                    s += 1.0 / rinv[a]
            else:
                s = 1.0 if a == c else 0.0
            wk[4 + tri(a, c)] = s
    for j in range(4):
        s = wk[4 + tri(j, j)]
        for q in range(j):
            s -= wk[4 + tri(j, q)] ** 2
        if not s > 0.0:
            return math.nan
        d = math.sqrt(s)
        wk[4 + tri(j, j)] = d
        for i in range(j + 1, 4):
            t = wk[4 + tri(i, j)]
            for q in range(j):
                t -= wk[4 + tri(i, q)] * wk[4 + tri(j, q)]
            wk[4 + tri(i, j)] = t / d
    nis = 0.0
    for i in range(4):  # forward substitution L v = -dbar (v in wk[14:18]); NIS = |v|^2
        t = -wk[i]
        for q in range(i):
            t -= wk[4 + tri(i, q)] * wk[14 + q]
        v = t / wk[4 + tri(i, i)]
        wk[14 + i] = v
        nis += v * v
    return nis


@standalone_kernel
def write_estimate(blk, nb, total, fs, out_x, out_p, k):
    """Weighted mean and covariance from the shifted moments; False if not finite."""
    ok = total > 0.0
    for a in range(4):
        ma = blk[nb, B_EX + a] / total
        out_x[k, a] = fs[1 + a] + ma
        ok = ok and math.isfinite(out_x[k, a])
        for c in range(a + 1):
            v = blk[nb, B_EXX + tri(a, c)] / total - ma * (blk[nb, B_EX + c] / total)
            if a == c:  # a variance is never negative, even when rounding says -1e-20
                v = max(v, 0.0)
            out_p[k, a, c] = v
            out_p[k, c, a] = v
            ok = ok and math.isfinite(v)
    for a in range(4):
        # a state every particle holds alike (an angle clamped at its end stop) has no
        # variance, so no covariance either: rounding leaves ~1e-17 there, which would make
        # the matrix indefinite
        if out_p[k, a, a] == 0.0:
            for c in range(4):
                if c != a:
                    out_p[k, a, c] = 0.0
                    out_p[k, c, a] = 0.0
    return ok


@standalone_kernel
def write_unknowns(blk, nb, total, fs, na, out_aug, k):
    """The unknowns' weighted means and variances (out_aug[k, 0], out_aug[k, 1]; a gyro
    bias's adds its conditional variance), and their means as the next step's shift
    (fs[FS_AUG:]) where finite."""
    for a in range(na):
        m = blk[nb, B_AX + a] / total
        v = max(blk[nb, B_AXX + a] / total - m * m, 0.0)
        if a >= A_B1:
            v += fs[FS_PB + a - A_B1]
        out_aug[k, 0, a], out_aug[k, 1, a] = fs[FS_AUG + a] + m, v
        if math.isfinite(out_aug[k, 0, a]) and math.isfinite(v):
            fs[FS_AUG + a] = out_aug[k, 0, a]


# Flat and long on purpose: with the work arrays, the model and the outputs as three named tuples
# (17 parameters instead of 32) the per-sample call took 85 instead of 81 us at N = 1024, as
# numba's dispatcher types a tuple argument in Python on every call. The parameters come in
# groups: the model code, the work arrays, the inputs, the model's vectors, the tuning, outputs.
@parallel_kernel
def pf_run(model, XX, AA, GG, lw, ew, cs, idx, blk, wk, st, fs, u_hold, u_now, z, mask,
           dt, p, qsd, qa, mcfg, rinv, bnd, method, seed, scheme, threshold, rough,
           out_x, out_p, out_aug, out_innov, out_nis, out_ess, out_derived, out_flags):
    """Run k = z.shape[0] steps, the particle set in place (inputs and outputs as for
    ukf_run, plus out_ess (k,)); scheme, threshold and rough as in the [pf] tuning. qa (NQA,):
    the unknowns' random walks and jumps (see kernels.pf_unknowns.advance_unknowns); out_aug
    (k, 2, NA) their means and variances, written only where AA has columns. mcfg (MC_SIZE,):
    the consistency monitor's settings and the torque errors whose consider term the reported
    angle variances add (kernels.mismatch; 0: none)."""
    # every array without its reference count (jit.borrow: the caller holds them for the
    # call), so that the blocks' threads and the per-particle code never touch a count
    (XX, AA, GG, lw, ew, cs, idx, blk, wk, st, fs, u_hold, u_now, z, mask, dt, p, qsd, qa, mcfg,
     rinv, bnd, out_x, out_p, out_aug, out_innov, out_nis, out_ess, out_derived,
     out_flags) = borrow((XX, AA, GG, lw, ew, cs, idx, blk, wk, st, fs, u_hold, u_now, z, mask,
                          dt, p, qsd, qa, mcfg, rinv, bnd, out_x, out_p, out_aug, out_innov,
                          out_nis, out_ess, out_derived, out_flags))
    n = XX.shape[1]
    na = AA.shape[2]
    nb = block_count(n)
    for k in range(z.shape[0]):
        step = np.uint64(st[0])
        cur = st[4]
        X, G, Xn, Gn = XX[cur], GG[cur], XX[1 - cur], GG[1 - cur]
        A, An = AA[cur], AA[1 - cur]
        flags = 0
        zk, mk, uk, dtk = z[k], mask[k], u_hold[k], dt[k]
        if not (mk[0] or mk[1] or mk[2] or mk[3]):
            flags |= FLAG_PREDICT_ONLY
        reff = rinv
        if na > 0:  # the gyro biases' shared conditional variance (kernels.pf_unknowns' note)
            reff = wk[18:22]
            rb_prepare(fs, qa, dtk, mk, rinv, reff)
        sd, fold = step_terms(model, na, qsd, qa, fs, dtk, p, wk)
        for b in numba.prange(nb):
            weigh_block(model, b, X, G, A, lw, fs, ew, cs, blk, uk, zk, mk, dtk, p, sd, qa,
                        reff, bnd, method, seed, step, fold)
        if na > 0:
            rb_finish(fs)
        spend_jitter(fs)
        combine(blk, nb, B_PW, B_PDD + 10)
        nis = innovation_nis(blk, nb, zk, mk, reff, wk, out_innov, k)
        lmax = scale_blocks(blk, nb)
        if not lmax >= LOG_TINY:
            for b in numba.prange(nb):
                recover_block(model, b, X, G, A, lw, fs, ew, cs, blk, zk, mk, p, reff, bnd,
                              seed, step)
            lmax = scale_blocks(blk, nb)
            flags |= FLAG_RECOVERED
            st[2] += 1
            if not lmax > -math.inf:  # nothing finite left: equal weights
                for b in range(nb):
                    for i in range(b * BLOCK, min(n, (b + 1) * BLOCK)):
                        lw[i] = 0.0
                    block_moments(b, X, A, lw, 0.0, fs, ew, cs, blk)
                lmax = scale_blocks(blk, nb)
        total = block_offsets(blk, nb)
        ess = total * total / blk[nb, B_E2]
        if not publish(blk, nb, total, fs, na, out_x, out_p, out_aug, k):
            flags |= FLAG_DIVERGED
            st[3] += 1
        flags |= doubt(model, out_x, out_p, out_aug, k, fs, na, uk, p, qa, mcfg, bnd, nis, mk, dtk)
        fs[0] = lmax + math.log(total)
        fs[9] = 1.0 / total
        out_nis[k] = nis
        out_ess[k] = ess
        if threshold >= 1.0 or ess < threshold * n or not ess >= 1.0:
            if scheme == SYSTEMATIC:
                u0 = uniform(draw(seed, step, 0, STREAM_RESAMPLE)[0])
                for b in numba.prange(nb):
                    systematic_copy_block(b, cs, blk, total, u0, X, G, A, Xn, Gn, An, lw, ew)
            else:
                stratified_walk(cs, ew, blk, total, seed, step, idx, scheme == RESIDUAL)
                for b in numba.prange(nb):
                    gather_block(b, idx, X, G, A, Xn, Gn, An, lw, ew, blk)
            st[4] = 1 - cur  # the offspring are the particle set now
            fs[0] = math.log(n)
            fs[9] = 1.0 / n
            for b in range(nb):
                blk[b, B_SCALE] = 1.0
            flags |= FLAG_RESAMPLED
            st[1] += 1
            if rough > 0.0:  # the jitter is added in the next step's propagation
                set_roughening(blk, nb, fs, na, qa, rough * n ** -0.25)
        if model == CRANE:
            derived(out_x[k], u_now[k], p, out_derived[k])
        out_flags[k] = flags
        st[0] += 1


@standalone_kernel
def step_terms(model, na, qsd, qa, fs, dt, p, wk):
    """What every particle of a step shares: its noise (sd = wk[22:29],
    kernels.pf_unknowns.process_sd) and the jib folded with the payload's last estimate
    (dynamics.fold_payload)."""
    sd = wk[22:29]
    process_sd(qsd, qa, fs, dt, sd)
    if model == CRANE and na > 0:
        return sd, fold_payload(p, payload_inertia(fs))
    return sd, (0.0, 0.0, 0.0, 0.0)


@standalone_kernel
def spend_jitter(fs):
    """A pending roughening jitter, and the monitor's widening, are spent by the step that
    added them."""
    for a in range(4):
        fs[5 + a] = 0.0
        fs[FS_WIDEN + a] = 0.0
    fs[FS_PAYR] = 0.0


@standalone_kernel
def set_roughening(blk, nb, fs, na, qa, scale):
    """The next step's jitter of the crane's states, and of the payload where the forces are
    not carried (forces_carried: an angle unmeasured): scale (max - min) of each over the
    offspring. The forces and the payload balance each other along a ridge (a lighter
    payload and a pulling lift cylinder hold the crane alike), and a jitter that scales with
    the cloud's spread (the jumps keep it kN and hundreds of kg wide) made them a random walk
    of kN a second-root that resampling steered along it: with all four sensors forces 10 kN
    off with a sigma of 0.5 kN, the suite's payload RMSE 58.5 kg (13.8 unroughened, 16.7 with
    the forces alone unroughened). Their walks and jumps keep them spread. Where an angle is
    unmeasured the payload's ridge is with that angle, and its jitter is what lets the
    cloud's angle follow the balance (gyro1,s2 unroughened: theta1 0.111 rad against 0.086)."""
    for a in range(4):
        fs[5 + a] = scale * component_range(blk, nb, a)
    if na > 0 and not forces_carried(qa):
        fs[FS_PAYR] = scale * component_range(blk, nb, 4)


@standalone_kernel
def publish(blk, nb, total, fs, na, out_x, out_p, out_aug, k):
    """Estimate k from the combined sums: the crane's state and covariance (the next step's
    shift; where not finite, the last estimate is kept and False returned), the unknowns'
    means and variances."""
    ok = write_estimate(blk, nb, total, fs, out_x, out_p, k)
    for a in range(4):
        if ok:
            fs[1 + a] = out_x[k, a]
        else:
            out_x[k, a] = fs[1 + a]
    if na > 0:
        write_unknowns(blk, nb, total, fs, na, out_aug, k)
    return ok


@standalone_kernel
def doubt(model, out_x, out_p, out_aug, k, fs, na, u, p, qa, mcfg, bnd, nis, mask, dt):
    """What estimate k adds to its covariance beyond the cloud's; returns FLAG_MISMATCH while
    the consistency monitor (kernels.mismatch, on this step's NIS) has it raised, else 0, and
    while raised widens the crane's reported covariance by the monitor's factor f, and the cloud
    with it: the next step's noise adds (f - 1) times each state's variance (fs[FS_WIDEN:],
    kernels.pf_unknowns.process_sd). A cloud whose model has lost the data keeps its spread
    otherwise, and resampling makes it narrower still. Then the consider term of an unmeasured
    angle (its next step's noise takes f - 1 times that too), of a gyro bias learnt only through
    its drift (pf_unknowns), which the particles do not hold, and the payload's
    (mcfg[MC_PAYLOAD_VAR]). The payload-step detector takes the NIS too."""
    f = mismatch_widening(fs[FS_MON:FS_MON + 2], mcfg, nis, mask, dt)
    if na > 0:
        watch_payload_step(fs, qa, mcfg, nis, mask, dt)
    if f > 1.0:
        for a in range(4):
            fs[FS_WIDEN + a] = (f - 1.0) * out_p[k, a, a]
            for c in range(4):
                out_p[k, a, c] *= f
    if model == CRANE and (mcfg[MC_TAU1] > 0.0 or mcfg[MC_TAU2] > 0.0):
        v1, v2 = report_consider(out_x, out_p, k, fs, na, u, p, mcfg, bnd, f, dt)
        if na > 0:
            report_unresolved_biases(out_p, out_aug, k, fs, qa, v1, v2, dt)
    if na > 0:
        out_aug[k, 1, A_MP] += mcfg[MC_PAYLOAD_VAR]
    return FLAG_MISMATCH if f > 0.0 else 0


@standalone_kernel
def component_range(blk, nb, c):
    """max - min of component c (the crane's 4 states, then the payload) over the offspring
    of all blocks."""
    lo, hi = math.inf, -math.inf
    for b in range(nb):
        lo = min(lo, blk[b, B_MIN + c])
        hi = max(hi, blk[b, B_MAXX + c])
    return hi - lo


@standalone_kernel
def pf_prior(model, X, G, A, lw, ew, blk, fs, x0, sd0, sda, p, bnd, seed):
    """Draw the prior particle set (serial: once per start); the unknowns from N(0, sda^2)."""
    for b in range(block_count(X.shape[0])):
        prior_block(model, b, X, G, lw, ew, blk, x0, sd0, p, bnd, seed)
    draw_unknowns(A, sda, fs, p, seed, np.uint64(0))
