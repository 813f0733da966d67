"""The particle filter's resampling as a tool: the parents its own code picks for given
weights, for tests and tools (kernels.pf_run runs the same code inside its step loop)."""

import numpy as np

from appliance.core.jit import standalone_kernel
from observers.kernels.pf import NB_COLS, NG, systematic_copy_block
from observers.kernels.philox import STREAM_RESAMPLE, draw, uniform
from observers.kernels.resample import (
    B_SCALE,
    B_TOTAL,
    BLOCK,
    RESIDUAL,
    SYSTEMATIC,
    block_count,
    block_offsets,
    stratified_walk,
)


@standalone_kernel
def resample_indices(scheme, w, seed, step, idx):
    """Parents of N offspring (idx, (N,)) for weights w (N,) under ``scheme``, by the particle
    filter's own resampling code: for systematic resampling it copies particle rows, so here
    each row holds its own index. For tests and tools."""
    n = w.shape[0]
    nb = block_count(n)
    blk = np.zeros((nb, NB_COLS))
    cs, ew = np.empty(n), w.copy()
    for b in range(nb):
        acc = 0.0
        for i in range(b * BLOCK, min(n, (b + 1) * BLOCK)):
            acc += w[i]
            cs[i] = acc
        blk[b, B_TOTAL] = acc
        blk[b, B_SCALE] = 1.0
    total = block_offsets(blk, nb)
    if scheme == SYSTEMATIC:
        X, Xn = np.zeros((n, 4)), np.zeros((n, 4))
        G, Gn = np.zeros((n, NG)), np.zeros((n, NG))
        A = np.zeros((n, 0))
        for i in range(n):
            X[i, 0] = i
        u0 = uniform(draw(seed, step, 0, STREAM_RESAMPLE)[0])
        for b in range(nb):
            systematic_copy_block(b, cs, blk, total, u0, X, G, A, Xn, Gn, A, np.zeros(n), ew)
        for j in range(n):
            idx[j] = int(Xn[j, 0])
    else:
        stratified_walk(cs, ew, blk, total, seed, step, idx, scheme == RESIDUAL)
