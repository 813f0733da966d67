"""The estimation loop's batch path in numba: a run of samples taken as the loop takes them one
at a time (observers.kernels.sample.take_sample and the loop's sensor timeout checks), for one
whole-run call of the observer. A pure function of arrays; it lives with the loop because it is
the loop's bookkeeping, not the model's.
"""

import numba
import numpy as np

import observers.kernels.jit  # noqa: F401  (the shared numba cache folder)

NM = 4  # measured channels first in a sample row, the four pressures after


@numba.njit(cache=True, nogil=True)
def take_run(vals, t, mask, u, last_seen, stale, stale_due, timeout_ns, check_ns,
             u_hold, u_now, z, present, changes, change_at):
    """Rows j of vals (m, 8) at sensor times t (m,): u_hold[j] = the pressures held before the
    sample, u (4,) updated with the present ones and u_now[j] = u after, z[j] the measured
    channels, present[j] = finite and switched on in mask, last_seen (8,) = t where a channel
    is there. Then, when t[j] >= stale_due[0], the timeout check: stale_due[0] = t[j] +
    check_ns and, if the stale set (t[j] - last_seen > timeout_ns) changed, the new set in
    changes[c] and j in change_at[c] (stale updated). Returns the number of changes."""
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
            u_now[j, i] = u[i]
            zi = vals[j, i]
            z[j, i] = zi
            ok = zi == zi
            if ok:
                last_seen[i] = tj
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
             np.zeros(8, np.int64), np.zeros(8, np.bool_), np.zeros(1, np.int64), 1, 1,
             np.zeros((m, 4)), np.zeros((m, 4)), np.zeros((m, 4)), np.zeros((m, 4), np.bool_),
             np.zeros((m, 8), np.bool_), np.zeros(m, np.int64))
