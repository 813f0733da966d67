"""Resampling of a particle set from its cumulative weights: systematic, stratified, residual.

Symbols: N particles in blocks of BLOCK, e (N,) the weights of each block relative to its own
scale, cs (N,) their running sum within the block, and per block (row b of blk) the block's
total blk[b, B_TOTAL], its scale blk[b, B_SCALE] (a block's weights times its scale are the
global unnormalised weights) and blk[b, B_OFFSET], the scaled sum of all blocks before it. So
the cumulative weight up to and including particle i is C_i = offset(b) + cs[i] scale(b), and
the whole is S = the last offset + the last scaled total. idx (N,) receives the parent of each
offspring.

Systematic resampling places N points (j + u) / N S, one uniform u for the whole set; particle
i gets the points in [C_{i-1}, C_i), i.e. offspring j in [ceil(N C_{i-1} / S - u),
ceil(N C_i / S - u)), which each block computes on its own (in parallel, as a GPU would from a
prefix sum). Both ends of an interval are computed from the same numbers as its neighbours',
so the offspring ranges tile 0..N-1 exactly (pf.systematic_copy_block copies each particle
into its range). Stratified (one uniform per point) and residual
(floor(N w) copies, then stratified on the remainders) walk the points in one serial pass.
"""

import math

from appliance.core.jit import inline_kernel, standalone_kernel
from observers.kernels.philox import STREAM_RESAMPLE, draw, uniform

SYSTEMATIC, STRATIFIED, RESIDUAL = 0, 1, 2
BLOCK = 256
#: columns of the per-block table used here (the particle filter owns the others)
B_TOTAL, B_OFFSET, B_SCALE = 0, 1, 2


@inline_kernel
def block_range(b, n):
    lo = b * BLOCK
    return lo, min(lo + BLOCK, n)


@inline_kernel
def block_count(n):
    return (n + BLOCK - 1) // BLOCK


@standalone_kernel
def block_offsets(blk, nb):
    """Exclusive prefix of the scaled block totals, in block order; returns the grand total."""
    acc = 0.0
    for b in range(nb):
        blk[b, B_OFFSET] = acc
        acc += blk[b, B_TOTAL] * blk[b, B_SCALE]
    return acc


@inline_kernel
def systematic_end(i, n, off, sc, cs, scale, u0):
    """One past the last offspring of particle i (of a block with offset off, scale sc)."""
    if i == n - 1:
        return n
    return min(n, max(0, int(math.ceil((off + cs[i] * sc) * scale - u0))))


@inline_kernel
def systematic_start(b, blk, total, u0, n):
    """The first offspring of block b's first particle."""
    return 0 if b == 0 else min(n, max(0, int(math.ceil(blk[b, B_OFFSET] * n / total - u0))))


@standalone_kernel
def stratified_walk(cs, ew, blk, total, seed, step, idx, residual):
    """Stratified resampling, or residual resampling (floor(N w) copies, stratified rest) when
    ``residual``; one serial pass over particles and points."""
    n = cs.shape[0]
    if residual:
        scale = n / total
        j = 0
        for i in range(n):
            copies = int(math.floor(ew[i] * blk[i // BLOCK, B_SCALE] * scale))
            for _ in range(copies):
                if j < n:
                    idx[j] = i
                    j += 1
        rest = n - j
        if rest == 0:
            return
        rtot = 0.0  # the remainders N w - floor(N w), walked as the weights are below
        for i in range(n):
            x = ew[i] * blk[i // BLOCK, B_SCALE] * scale
            rtot += x - math.floor(x)
        i = 0
        x = ew[0] * blk[0, B_SCALE] * scale
        acc = x - math.floor(x)
        for k in range(rest):
            pos = (k + uniform(draw(seed, step, k, STREAM_RESAMPLE)[0])) / rest * rtot
            while acc <= pos and i < n - 1:
                i += 1
                x = ew[i] * blk[i // BLOCK, B_SCALE] * scale
                acc += x - math.floor(x)
            idx[j] = i
            j += 1
        return
    i = 0
    acc = blk[0, B_OFFSET] + cs[0] * blk[0, B_SCALE]
    for k in range(n):
        pos = (k + uniform(draw(seed, step, k, STREAM_RESAMPLE)[0])) / n * total
        while acc <= pos and i < n - 1:
            i += 1
            b = i // BLOCK
            acc = blk[b, B_OFFSET] + cs[i] * blk[b, B_SCALE]
        idx[k] = i


@standalone_kernel
def combine(blk, nb, c0, c1):
    """Row nb of blk = the sum over blocks of columns c0..c1-1, added in block order."""
    for c in range(c0, c1):
        acc = 0.0
        for b in range(nb):
            acc += blk[b, c]
        blk[nb, c] = acc
