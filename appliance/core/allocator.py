"""The C allocator's thresholds for a process that estimates recording after recording.

A recording's estimate allocates and frees arrays of megabytes (the decoded samples, the
run's outputs, the CSV's text). glibc serves a block above its mmap threshold with fresh pages
from the kernel and returns it on free, and trims the heap's free top above its trim
threshold: each recording then faults in every page anew (the kernel zeroes each). dask's
nanny starts its workers with a 64 KiB trim threshold (distributed.nanny.pre-spawn-environ),
so that freed memory shows in its memory monitor at once: a worker then took 1.1 million page
faults and 4 s of system time for 24 recordings of 40 s, against 42 thousand and 0.7 s with
the thresholds below, and ran at half the speed of the same loop in one process.
"""

from __future__ import annotations

import ctypes
import ctypes.util

#: mallopt's parameters (malloc.h)
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
#: blocks up to this size come from the heap and are reused there (glibc's largest mmap
#: threshold on a 64-bit machine)
MMAP_THRESHOLD = 32 * 1024 * 1024
#: the heap keeps this much free memory at its top before it gives any back
TRIM_THRESHOLD = 256 * 1024 * 1024


def keep_freed_memory() -> bool:
    """Set this process's allocator to reuse freed blocks instead of returning them to the
    kernel (see the module's note); False where the C library is not glibc's (nothing done)."""
    name = ctypes.util.find_library("c")
    if not name:
        return False
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)
                and mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD))
