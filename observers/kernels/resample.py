"""Resampling of a particle set from its cumulative weights: systematic, stratified, residual.

Symbols: N particles, e (N,) unnormalised weights, cs (N,) their running sum within each block
of BLOCK particles, blk[b, B_TOTAL] a block's total and blk[b, B_OFFSET] the sum of all blocks
before it, so that the cumulative weight up to and including particle i is
offset(block of i) + cs[i] and the whole is S = offset(last) + total(last). idx (N,) receives
the parent of each offspring, in ascending parent order.

Systematic resampling places N points (j + u) / N S, one uniform u for the whole set; particle
i gets the points in [C_{i-1}, C_i), i.e. offspring j in [ceil(N C_{i-1} / S - u),
ceil(N C_i / S - u)), which each block computes on its own (in parallel, as a GPU would from a
prefix sum). Both ends of an interval are computed from the same numbers as its neighbours',
so the offspring ranges tile 0..N-1 exactly. Stratified (one uniform per point) and residual
(floor(N w) copies, then stratified on the remainders) walk the points in one pass.
"""

import math

import numpy as np

from observers.kernels.jit import kernel
from observers.kernels.philox import STREAM_RESAMPLE, draw, uniform

SYSTEMATIC, STRATIFIED, RESIDUAL = 0, 1, 2
BLOCK = 256
#: columns of the per-block table used here (the particle filter owns the others)
B_TOTAL, B_OFFSET = 0, 1


@kernel
def block_range(b, n):
    lo = b * BLOCK
    return lo, min(lo + BLOCK, n)


@kernel
def block_count(n):
    return (n + BLOCK - 1) // BLOCK


@kernel
def block_offsets(blk, col_total, col_offset, nb):
    """Exclusive prefix of the block totals, in block order; returns the grand total."""
    acc = 0.0
    for b in range(nb):
        blk[b, col_offset] = acc
        acc += blk[b, col_total]
    return acc


@kernel
def systematic_block(b, cs, blk, col_offset, total, u0, idx):
    """Offspring of the particles of block b under systematic resampling (see module doc)."""
    n = cs.shape[0]
    lo, hi = block_range(b, n)
    off = blk[b, col_offset]
    scale = n / total
    c_prev = off
    j_lo = int(math.ceil(c_prev * scale - u0)) if b > 0 else 0
    for i in range(lo, hi):
        c = off + cs[i]
        j_hi = n if i == n - 1 else int(math.ceil(c * scale - u0))
        j_lo = max(j_lo, 0)
        j_hi = min(j_hi, n)
        for j in range(j_lo, j_hi):
            idx[j] = i
        j_lo = max(j_lo, j_hi)


@kernel
def stratified_walk(cs, blk, col_offset, total, seed, step, idx, ew, residual):
    """Stratified resampling, or residual resampling (floor(N w) copies, stratified rest) when
    ``residual``; one serial pass over particles and points."""
    n = cs.shape[0]
    j = 0
    if residual:
        scale = n / total
        for i in range(n):
            copies = int(math.floor(ew[i] * scale))
            for _ in range(copies):
                if j < n:
                    idx[j] = i
                    j += 1
        rest = n - j
        if rest == 0:
            return
        # remainders N w - floor(N w), walked in the same way as the weights below
        rtot = 0.0
        for i in range(n):
            x = ew[i] * scale
            rtot += x - math.floor(x)
        i, acc = 0, 0.0
        x = ew[0] * scale
        acc = x - math.floor(x)
        for k in range(rest):
            pos = (k + uniform(draw(seed, step, k, STREAM_RESAMPLE)[0])) / rest * rtot
            while acc <= pos and i < n - 1:
                i += 1
                x = ew[i] * scale
                acc += x - math.floor(x)
            idx[j] = i
            j += 1
        return
    i = 0
    b = 0
    acc = blk[0, col_offset] + cs[0]
    for k in range(n):
        pos = (k + uniform(draw(seed, step, k, STREAM_RESAMPLE)[0])) / n * total
        while acc <= pos and i < n - 1:
            i += 1
            b = i // BLOCK
            acc = blk[b, col_offset] + cs[i]
        idx[k] = i


@kernel
def resample_indices(scheme, w, seed, step, idx):
    """Parents of N offspring for weights w (N,) under ``scheme``: the same block-wise code
    the particle filter runs, for tests and tools. Writes idx (N,)."""
    n = w.shape[0]
    nb = block_count(n)
    blk = np.zeros((nb, 2))
    cs = np.empty(n)
    for b in range(nb):
        lo, hi = block_range(b, n)
        acc = 0.0
        for i in range(lo, hi):
            acc += w[i]
            cs[i] = acc
        blk[b, B_TOTAL] = acc
    total = block_offsets(blk, B_TOTAL, B_OFFSET, nb)
    if scheme == SYSTEMATIC:
        u0 = uniform(draw(seed, step, 0, STREAM_RESAMPLE)[0])
        for b in range(nb):
            systematic_block(b, cs, blk, B_OFFSET, total, u0, idx)
    else:
        stratified_walk(cs, blk, B_OFFSET, total, seed, step, idx, w, scheme == RESIDUAL)
