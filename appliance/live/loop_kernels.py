"""The estimation loop's kernels: pure functions of arrays that live with the loop because they
are its bookkeeping, not the model's. One call instead of half a dozen small numpy operations
per sample on the 1 kHz path.

Symbols: v the sample row in CHANNELS order (s1, s2, gyro1, gyro2 | p1a, p1b, p2a, p2b; NaN
absent), z the measured channels, u the pressures held over absent readings, u_prev the
pressures before this sample (the input over the step to it), present the channels used.

- ``take_sample``: a live sample as the observers see it (z, held u, mask, last seen);
- ``store_estimate``: the observer's estimate into the loop's state and its block row;
- ``take_run``: a run of samples taken as the loop takes them one at a time (take_sample and
  the sensor timeout checks), for one whole-run call of the observer (the batch path).
"""

import math

import numpy as np

from appliance.core.jit import kernel, standalone_kernel

NM = 4  # measured channels first in a sample row, the four pressures after


@kernel
def take_sample(v, mask, t, u, u_prev, z, present, last_seen, seen):
    """Fill z, present (channel there and switched on), hold u (u_prev keeps the previous),
    and note the sensor time t (ns) of every channel present in last_seen (8,), and count it
    in seen (8,)."""
    for i in range(4):
        u_prev[i] = u[i]
        p = v[4 + i]
        if p == p:
            u[i] = p
            last_seen[4 + i] = t
            seen[4 + i] += 1
        zi = v[i]
        z[i] = zi
        ok = zi == zi
        if ok:
            last_seen[i] = t
            seen[i] += 1
        present[i] = ok and mask[i]


@kernel
def store_estimate(x_obs, P, x, sigma, row_x, row_sigma, row_P):
    """Copy the observer's state out (x, sigma = sqrt(diag P)) and into a block's row."""
    for i in range(4):
        x[i] = x_obs[i]
        s = math.sqrt(P[i, i]) if P[i, i] >= 0.0 else math.nan
        sigma[i] = s
        row_x[i] = x_obs[i]
        row_sigma[i] = s
        for j in range(4):
            row_P[i, j] = P[i, j]


@standalone_kernel
def take_run(vals, t, mask, u, last_seen, seen, stale, stale_due, timeout_ns, check_ns,
             u_hold, u_now, z, present, changes, change_at):
    """Rows j of vals (m, 8) at sensor times t (m,): u_hold[j] = the pressures held before the
    sample, u (4,) updated with the present ones and u_now[j] = u after, z[j] the measured
    channels, present[j] = finite and switched on in mask, last_seen (8,) = t where a channel
    is there (counted in seen (8,)). Then, when t[j] >= stale_due[0], the timeout check:
    stale_due[0] = t[j] + check_ns and, if the stale set (t[j] - last_seen > timeout_ns)
    changed, the new set in changes[c] and j in change_at[c] (stale updated). Returns the
    number of changes."""
    nc = 0
    nch = last_seen.shape[0]
    for j in range(vals.shape[0]):
        tj = t[j]
        for i in range(NM):
            u_hold[j, i] = u[i]
            p = vals[j, NM + i]
            if p == p:
                u[i] = p
                last_seen[NM + i] = tj
                seen[NM + i] += 1
            u_now[j, i] = u[i]
            zi = vals[j, i]
            z[j, i] = zi
            ok = zi == zi
            if ok:
                last_seen[i] = tj
                seen[i] += 1
            present[j, i] = ok and mask[i]
        if tj >= stale_due[0]:
            stale_due[0] = tj + check_ns
            changed = False
            for c in range(nch):
                s = (tj - last_seen[c]) > timeout_ns
                if s != stale[c]:
                    changed = True
                    stale[c] = s
            if changed:
                for c in range(nch):
                    changes[nc, c] = stale[c]
                change_at[nc] = j
                nc += 1
    return nc


_warm = False


def warm() -> None:
    """Load the kernel with the loop's argument types, so that no batch pays for it (once a
    process)."""
    global _warm
    if _warm:
        return
    _warm = True
    m = 1
    take_run(np.zeros((m, 8)), np.zeros(m, np.int64), np.ones(4, np.bool_), np.zeros(4),
             np.zeros(8, np.int64), np.zeros(8, np.int64), np.zeros(8, np.bool_),
             np.zeros(1, np.int64), 1, 1,
             np.zeros((m, 4)), np.zeros((m, 4)), np.zeros((m, 4)), np.zeros((m, 4), np.bool_),
             np.zeros((m, 8), np.bool_), np.zeros(m, np.int64))
