"""ctypes binding of the particle filter's C API (boomstate_pf.h): the CUDA library, or its
host build (the same shared code on one CPU thread, which the tests check against numba).

The library is looked for at $BOOMSTATE_CUDA_LIB, else in observers/cuda/build/ (``make``
builds it there when nvcc is on the PATH). Nothing here needs the library to import.
"""

from __future__ import annotations

import ctypes
import os
from pathlib import Path

import numpy as np

from appliance.core.errors import ObserverError

BUILD = Path(__file__).resolve().parent / "build"
CUDA_LIBRARY = BUILD / "libboomstate_pf.so"
HOST_LIBRARY = BUILD / "libboomstate_pf_host.so"
API_VERSION = 3

_D = ctypes.POINTER(ctypes.c_double)
_U8 = ctypes.POINTER(ctypes.c_uint8)
_I64 = ctypes.POINTER(ctypes.c_int64)
_U64 = ctypes.POINTER(ctypes.c_uint64)
_loaded: dict[str, ctypes.CDLL] = {}


def library_path() -> Path:
    return Path(os.environ.get("BOOMSTATE_CUDA_LIB") or CUDA_LIBRARY)


def load(path: str | Path | None = None) -> ctypes.CDLL:
    """The library at ``path`` (default: library_path()), its functions typed; ObserverError
    when it is missing, does not load, or speaks another API version."""
    path = Path(path or library_path())
    key = str(path)
    if key in _loaded:
        return _loaded[key]
    if not path.exists():
        raise ObserverError(f"the CUDA particle filter library {path} is not built (run `make` "
                            "where nvcc is installed)")
    try:
        lib = ctypes.CDLL(str(path))
    except OSError as e:
        raise ObserverError(f"{path}: cannot load the CUDA particle filter library: {e}") from e
    lib.bs_pf_api_version.restype = ctypes.c_int
    if lib.bs_pf_api_version() != API_VERSION:
        raise ObserverError(f"{path}: API version {lib.bs_pf_api_version()}, this boomstate "
                            f"speaks {API_VERSION} (rebuild with `make`)")
    for name in ("bs_pf_backend", "bs_pf_last_error", "bs_pf_device_name"):
        getattr(lib, name).restype = ctypes.c_char_p
    lib.bs_pf_device_count.restype = ctypes.c_int
    lib.bs_pf_create.restype = ctypes.c_void_p
    lib.bs_pf_create.argtypes = [ctypes.c_int, ctypes.c_int, _D, ctypes.c_int, _D, _D, _D,
                                 ctypes.c_int, ctypes.c_double, ctypes.c_double, _U64]
    lib.bs_pf_reset.argtypes = [ctypes.c_void_p, _D, _D]
    lib.bs_pf_run.argtypes = [ctypes.c_void_p, ctypes.c_int, _D, _D, _D, _U8, _D, _D, _D, _D,
                              _D, _D, _D, _U8]
    lib.bs_pf_state.argtypes = [ctypes.c_void_p, ctypes.c_int, _I64, _D]
    lib.bs_pf_states.argtypes = [ctypes.c_void_p, _I64, _D]
    lib.bs_pf_particles.argtypes = [ctypes.c_void_p, ctypes.c_int, _D, _D]
    lib.bs_pf_set_bounds.argtypes = [ctypes.c_void_p, _D]
    lib.bs_pf_set_path.argtypes = [ctypes.c_void_p, ctypes.c_int]
    lib.bs_pf_path.argtypes = [ctypes.c_void_p]
    lib.bs_pf_destroy.argtypes = [ctypes.c_void_p]
    lib.bs_pf_destroy.restype = None
    _loaded[key] = lib
    return lib


def gpu_available() -> bool:
    """The CUDA library loads and sees a GPU."""
    try:
        lib = load()
    except ObserverError:
        return False
    return lib.bs_pf_backend() == b"cuda" and lib.bs_pf_device_count() > 0


def _ptr(a: np.ndarray, kind):
    return a.ctypes.data_as(kind)


def _c(a, dtype) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=dtype)


PATHS = {"auto": 0, "block": 1, "graph": 2}


def _bounds(bnd: np.ndarray) -> np.ndarray:
    """The nine joint bounds the library reads (start.joint_bounds: the UKF's on-stop ones
    after them are not the particle filter's)."""
    if np.size(bnd) < 9:
        raise ObserverError(f"the joint bounds must hold the 9 of start.joint_bounds, got "
                            f"{np.size(bnd)}")
    return _c(np.ravel(bnd)[:9], np.float64)


class Engine:
    """One handle of the C API: ``filters`` filters of n particles each (a fleet when > 1)."""

    def __init__(self, n: int, p: np.ndarray, qsd: np.ndarray, rinv: np.ndarray,
                 bnd: np.ndarray, method: int, threshold: float, rough: float,
                 seeds: list[int], library: str | Path | None = None):
        bnd = _bounds(bnd)
        self.lib = load(library)
        self.kind = self.lib.bs_pf_backend().decode()
        if self.kind == "cuda" and self.lib.bs_pf_device_count() < 1:
            raise ObserverError("the CUDA particle filter needs an NVIDIA GPU; none was found")
        self.n, self.filters = int(n), len(seeds)
        self._keep = [_c(p, np.float64), _c(qsd, np.float64), _c(rinv, np.float64),
                      _c(bnd, np.float64)]
        seeds_arr = np.array(seeds, dtype=np.uint64)
        h = self.lib.bs_pf_create(self.n, self.filters, _ptr(self._keep[0], _D),
                                  len(self._keep[0]), _ptr(self._keep[1], _D),
                                  _ptr(self._keep[2], _D), _ptr(self._keep[3], _D),
                                  int(method), float(threshold), float(rough),
                                  _ptr(seeds_arr, _U64))
        if not h:
            raise ObserverError(f"CUDA particle filter: {self._error()}")
        self.handle = ctypes.c_void_p(h)
        self.st = np.zeros((self.filters, 5), np.int64)
        self.fs = np.zeros((self.filters, 10))

    def _error(self) -> str:
        return self.lib.bs_pf_last_error().decode(errors="replace")

    def _check(self, rc: int) -> None:
        if rc != 0:
            raise ObserverError(f"CUDA particle filter: {self._error()}")

    @property
    def device(self) -> str:
        """The GPU's name, or what runs the host build."""
        if self.kind == "host":
            return "the host build (one CPU thread)"
        return self.lib.bs_pf_device_name().decode(errors="replace")

    def set_bounds(self, bnd: np.ndarray) -> None:
        """The joint bounds (the first nine of start.joint_bounds) from the next run on."""
        self._keep[3] = _bounds(bnd)
        self._check(self.lib.bs_pf_set_bounds(self.handle, _ptr(self._keep[3], _D)))

    def set_path(self, path: str) -> None:
        self._check(self.lib.bs_pf_set_path(self.handle, PATHS[path]))

    @property
    def path(self) -> str:
        code = self.lib.bs_pf_path(self.handle)
        return {v: k for k, v in PATHS.items()}.get(code, str(code))

    def reset(self, x0: np.ndarray, sd0: np.ndarray) -> None:
        """x0, sd0: (filters, 4) or (4,) for every filter."""
        x0 = _c(np.broadcast_to(x0, (self.filters, 4)), np.float64)
        sd0 = _c(np.broadcast_to(sd0, (self.filters, 4)), np.float64)
        self._check(self.lib.bs_pf_reset(self.handle, _ptr(x0, _D), _ptr(sd0, _D)))
        self.sync_state()

    def run(self, u_hold, u_now, z, mask, dt, x, P, innov, nis, ess, derived, flags) -> None:  # noqa: N803
        """Inputs (filters, k, 4) / (filters, k) (or without the filter axis for one filter);
        the outputs are written in place and must be C-contiguous of the C API's types."""
        k = int(np.shape(dt)[-1])
        ins = [_c(u_hold, np.float64), _c(u_now, np.float64), _c(z, np.float64),
               _c(mask, np.uint8), _c(dt, np.float64)]
        if ins[0].size != self.filters * k * 4:
            raise ObserverError("CUDA particle filter: inputs do not match the filter count")
        for a, dtype in ((x, np.float64), (P, np.float64), (innov, np.float64),
                         (nis, np.float64), (ess, np.float64), (derived, np.float64),
                         (flags, np.uint8)):
            if a.dtype != dtype or not a.flags.c_contiguous:
                raise ObserverError("CUDA particle filter: an output array of the wrong kind")
        self._check(self.lib.bs_pf_run(
            self.handle, k, _ptr(ins[0], _D), _ptr(ins[1], _D), _ptr(ins[2], _D),
            _ptr(ins[3], _U8), _ptr(ins[4], _D), _ptr(x, _D), _ptr(P, _D), _ptr(innov, _D),
            _ptr(nis, _D), _ptr(ess, _D), _ptr(derived, _D), _ptr(flags, _U8)))
        self.sync_state()

    def sync_state(self) -> None:
        """Every filter's counters and scalars, in one call (one copy from a GPU)."""
        self._check(self.lib.bs_pf_states(self.handle, _ptr(self.st, _I64), _ptr(self.fs, _D)))

    def particles(self, filter_index: int = 0) -> tuple[np.ndarray, np.ndarray]:
        X, lw = np.empty((self.n, 4)), np.empty(self.n)  # noqa: N806
        self._check(self.lib.bs_pf_particles(self.handle, filter_index, _ptr(X, _D),
                                             _ptr(lw, _D)))
        return X, lw

    def close(self) -> None:
        if getattr(self, "handle", None) is not None:
            self.lib.bs_pf_destroy(self.handle)
            self.handle = None

    def __del__(self):
        self.close()
