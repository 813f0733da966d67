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
from numba.core import cgutils, types
from numba.extending import intrinsic

_ROOT = Path(__file__).resolve().parents[2]
#: every module that defines kernels (their callers' binaries depend on them); a test checks
#: that each module using these decorators is listed
KERNEL_MODULES = (
    "appliance/live/loop_kernels.py",
    "appliance/recording/csv_splice.py", "appliance/recording/json_rows.py",
    "appliance/recording/mcap_scan.py", "drivers/twin/plant.py",
    "observers/model/dynamics.py", "observers/model/geometry.py", "observers/model/layout.py",
    "observers/kernels/consider.py", "observers/kernels/mismatch.py",
    "observers/kernels/pf.py", "observers/kernels/pf_run.py", "observers/kernels/philox.py",
    "observers/kernels/pf_tools.py", "observers/kernels/pf_unknowns.py",
    "observers/kernels/resample.py", "observers/kernels/ukf.py",
    "observers/kernels/ukf_consistency.py",
    "observers/kernels/ukf_sigma.py", "observers/kernels/ukf_work.py",
    "observers/observability.py",
)
_KERNEL_SOURCES = [_ROOT / m for m in KERNEL_MODULES]


def cache_base() -> Path:
    """$BOOMSTATE_CACHE_DIR, else $NUMBA_CACHE_DIR, else ~/.cache/boomstate: where the kernel
    cache (and what else is built once per install, such as the reference recording) lives."""
    return Path(os.environ.get("BOOMSTATE_CACHE_DIR") or os.environ.get("NUMBA_CACHE_DIR")
                or Path.home() / ".cache" / "boomstate")


def _cache_dir() -> str:
    h = hashlib.sha256(numba.__version__.encode())
    h.update(Path(__file__).read_bytes())  # the flags and ``borrow`` below are in every binary
    for f in _KERNEL_SOURCES:
        if f.exists():
            h.update(f.name.encode())
            h.update(f.read_bytes())
    return str(cache_base() / f"numba-{h.hexdigest()[:16]}")


CACHE_DIR = _cache_dir()
numba.config.CACHE_DIR = CACHE_DIR

#: cache=True keeps compiled kernels across processes; error_model="numpy" makes a division by
#: zero give inf/nan (checked by callers) instead of raising inside the 1 kHz loop. A call from
#: one kernel to another is left to LLVM, which inlines what pays: inlining every call at
#: numba's level too made a cold cache cost 6 minutes of compiling (the UKF alone 142 s, now
#: 28 s) for no gain outside the particle filter's per-particle code (with it the augmented
#: UKF was 16% slower, the 4-state one 15% faster)
kernel = numba.njit(cache=True, nogil=True, error_model="numpy", fastmath=False)

#: the same flags, inlined into each caller at numba's level: the particle filter's
#: per-particle code (kernels.pf, pf_unknowns, philox, resample), 1.5 times faster so than
#: with calls (600 against 400 us a step at N = 1024 on one thread) at a minute of compiling
inline_kernel = numba.njit(cache=True, nogil=True, error_model="numpy", fastmath=False,
                           inline="always")

#: kernel's flags, named for what is never to be inlined: entry points called from Python (the
#: file and loop kernels) and the particle filter's code that runs once per step or less
#: (combining block sums, collapse recovery, the prior), beside its inline_kernel code
standalone_kernel = numba.njit(cache=True, nogil=True, error_model="numpy", fastmath=False)

#: the same flags with numba's parallel loops (prange): the particle filter's block-parallel run
parallel_kernel = numba.njit(cache=True, nogil=True, error_model="numpy", fastmath=False,
                             parallel=True)


def _borrowed(context, builder, ty, value):
    """The array value of type ty with a null meminfo and parent (see borrow)."""
    src = context.make_array(ty)(context, builder, value=value)
    out = context.make_array(ty)(context, builder)
    for name in ("nitems", "itemsize", "data", "shape", "strides"):
        setattr(out, name, getattr(src, name))
    out.meminfo = cgutils.get_null_value(out.meminfo.type)
    out.parent = cgutils.get_null_value(out.parent.type)
    return out._getvalue()


@intrinsic
def borrow(typingctx, arrays):
    """The arrays of the tuple ``arrays`` without their reference counts: the same data,
    shapes and strides, no meminfo. Every array a kernel hands to another, and every view it
    takes, costs an atomic increment and decrement of the owner's count (a locked
    instruction, which also stalls the arithmetic around it; across threads the count's cache
    line moves between cores), and numba's pruning leaves most of them where the callee
    branches: the UKF's step made 170 such pairs, 45% of its time. A borrowed array's views
    and calls skip them. Only for arrays that outlive the kernel's use of them (an entry
    point's arguments, which its caller holds), never returned, stored or kept past the
    call."""
    if not (isinstance(arrays, types.BaseTuple)
            and all(isinstance(t, types.Array) for t in arrays.types)):
        return None

    def codegen(context, builder, signature, args):
        items = [_borrowed(context, builder, t, builder.extract_value(args[0], i))
                 for i, t in enumerate(arrays.types)]
        return context.make_tuple(builder, signature.return_type, items)

    return arrays(arrays), codegen
