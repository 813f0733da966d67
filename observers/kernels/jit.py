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
#: every module that defines kernels (their callers' binaries depend on them)
_KERNEL_SOURCES = sorted((_ROOT / "observers" / "kernels").glob("*.py")) + [
    _ROOT / "drivers" / "twin_plant.py"]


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

#: the same flags, compiled on its own instead of inlined: for the particle filter's code that
#: runs once per step or less (combining block sums, collapse recovery, the prior), which would
#: otherwise be compiled again inside every caller at no gain in speed
rare_kernel = numba.njit(cache=True, nogil=True, error_model="numpy", fastmath=False)
