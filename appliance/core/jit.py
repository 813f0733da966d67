"""The one jit decorator every kernel uses, so flags and caching are the same everywhere.

numba keys a cached kernel on its own source file only, so a change elsewhere (a layout index,
a kernel it calls) would leave a stale binary in use. The cache therefore lives in a folder named
by a digest of every kernel source and the numba version: any change compiles afresh, an
unchanged install reuses the cache across restarts. The base folder is $BOOMSTATE_CACHE_DIR,
else $NUMBA_CACHE_DIR, else ~/.cache/boomstate.
"""

import hashlib
import os
from pathlib import Path

import numba

_ROOT = Path(__file__).resolve().parents[2]
#: every module that defines kernels (their callers' binaries depend on them); a test checks
#: that each module using these decorators is listed
KERNEL_MODULES = (
    "appliance/live/loop_kernels.py",
    "appliance/recording/csv_splice.py", "appliance/recording/json_rows.py",
    "appliance/recording/mcap_scan.py", "drivers/twin/plant.py",
    "observers/model/dynamics.py", "observers/model/geometry.py", "observers/model/layout.py",
    "observers/kernels/consider.py",
    "observers/kernels/pf.py", "observers/kernels/pf_run.py", "observers/kernels/philox.py",
    "observers/kernels/pf_tools.py", "observers/kernels/pf_unknowns.py",
    "observers/kernels/resample.py", "observers/kernels/ukf.py",
    "observers/kernels/ukf_consistency.py",
    "observers/kernels/ukf_sigma.py", "observers/kernels/ukf_work.py",
    "observers/observability.py",
)
_KERNEL_SOURCES = [_ROOT / m for m in KERNEL_MODULES]


def _cache_dir() -> str:
    h = hashlib.sha256(numba.__version__.encode())
    for f in _KERNEL_SOURCES:
        if f.exists():
            h.update(f.name.encode())
            h.update(f.read_bytes())
    base = (os.environ.get("BOOMSTATE_CACHE_DIR") or os.environ.get("NUMBA_CACHE_DIR")
            or str(Path.home() / ".cache" / "boomstate"))
    return str(Path(base) / f"numba-{h.hexdigest()[:16]}")


CACHE_DIR = _cache_dir()
numba.config.CACHE_DIR = CACHE_DIR

#: cache=True keeps compiled kernels across processes; error_model="numpy" makes a division by
#: zero give inf/nan (checked by callers) instead of raising inside the 1 kHz loop.
kernel = numba.njit(cache=True, nogil=True, error_model="numpy", fastmath=False, inline="always")

#: the same flags, compiled on its own instead of inlined: for entry points called from Python
#: (the file and loop kernels) and for the particle filter's code that runs once per step or
#: less (combining block sums, collapse recovery, the prior), which would otherwise be compiled
#: again inside every caller at no gain in speed
standalone_kernel = numba.njit(cache=True, nogil=True, error_model="numpy", fastmath=False)

#: the same flags with numba's parallel loops (prange): the particle filter's block-parallel run
parallel_kernel = numba.njit(cache=True, nogil=True, error_model="numpy", fastmath=False,
                             parallel=True)
