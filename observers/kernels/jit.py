"""The one jit decorator every kernel uses, so flags and caching are the same everywhere."""

import numba

#: cache=True keeps compiled kernels across processes; error_model="numpy" makes a division by
#: zero give inf/nan (checked by callers) instead of raising inside the 1 kHz loop.
kernel = numba.njit(cache=True, nogil=True, error_model="numpy", fastmath=False)
