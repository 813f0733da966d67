"""A live sample as the observers see it: the measured channels, the held inputs, the mask.

Symbols: v the sample row in CHANNELS order (s1, s2, gyro1, gyro2 | p1a, p1b, p2a, p2b; NaN
absent), z the measured channels, u the pressures held over absent readings, u_prev the
pressures before this sample (the input over the step to it), present the channels used.
One call instead of half a dozen small numpy operations per sample on the 1 kHz path.
"""

import math

from observers.kernels.jit import kernel


@kernel
def take_sample(v, mask, t, u, u_prev, z, present, last_seen):
    """Fill z, present (channel there and switched on), hold u (u_prev keeps the previous),
    and note the sensor time t (ns) of every channel present in last_seen (8,)."""
    for i in range(4):
        u_prev[i] = u[i]
        p = v[4 + i]
        if p == p:
            u[i] = p
            last_seen[4 + i] = t
        zi = v[i]
        z[i] = zi
        ok = zi == zi
        if ok:
            last_seen[i] = t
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
