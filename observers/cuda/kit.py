"""The device kit: the CUDA particle filter's check on a GPU host that has only Python, numpy
and a copy of this tree (no package index, no numba, no MCAP reader), in bounded stages.

``make device-kit`` prepares it here (appliance/bench/device_kit.py: the reference arrays and
the numba filter's results as observers/cuda/build/kit/kit.npz, the host build, the CUDA
library where nvcc is). There, with observers/cuda/build carried along::

    python3 -m observers.cuda.kit --out "$OUT"

Stages, each in a process of its own under its own time limit, each result appended to
OUT/kit.jsonl as a JSON line and flushed the moment it is known (a stage that hangs, or a
machine taken back, leaves every line before it):
  0 environment: Python, numpy, the GPU and driver (nvidia-smi), nvcc, the libraries: loaded,
    or the error string; the CUDA one rebuilt there by nvcc for the GPU's architecture (the
    -Xptxas -v report kept) when the carried one cannot run a first launch
  1 parity with the host build (the same shared code on the CPU): at most 1e-6 sigma apart,
    the same flags and resample counts, on the block path, the graph path with a short last
    team, a weight collapse; and bit for bit on the device itself: a fleet of 3 = 3 single
    filters, 200 live calls = one batch of 200
  2 compute-sanitizer's memcheck, racecheck and synccheck on a 20-step cut
  3 parity with the numba filter's carried results: N = 1024 over the whole recording,
    N = 16,384 on the graph path
  4 timings (2 and 4: observers/cuda/kit_device.py)
``--library host`` runs the stages against the host build (CI runs 0, 1 and 3 so, in a venv
with numpy and msgpack alone).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

CUDA_DIR = Path(__file__).resolve().parent
ROOT = CUDA_DIR.parents[1]
KIT_DIR = CUDA_DIR / "build" / "kit"
#: the long references: (case, particles, path, steps; 0: the whole recording)
LONG = (("long_1024", 1024, "block", 0), ("long_graph_16384", 16_384, "graph", 4000))
SENSORS = "gyro1,s2"
#: the carried references' sources: changed, the references are stale (and the kit says so)
SOURCES = ("observers/cuda", "observers/kernels", "observers/model")
PARITY_SIGMA = 1e-6
#: stage -> (name, seconds it may take at most); the whole kit stops at DEADLINE_S
STAGES = {0: ("environment", 200), 1: ("parity with the host build", 90),
          2: ("compute-sanitizer", 150), 3: ("parity with the numba filter", 90),
          4: ("timings", 200)}
DEADLINE_S = 420
#: the sensor sets a fleet's cranes take in turn
FLEET_SETS = ("gyro1,s2", "all", "s1,s2", "gyro1,gyro2", "s2", "none")
#: what the kit may import beyond the standard library: what that host's image has
ALLOWED = {"numpy", "msgpack", "observers", "observers.cuda", "observers.cuda.binding",
           "observers.cuda.kit", "observers.cuda.kit_device", "appliance", "appliance.core",
           "appliance.core.errors", "appliance.core.channels"}


def source_digest() -> str:
    """A digest of the library's and the numba filter's sources and the shipped settings."""
    h = hashlib.sha256()
    code = {"observers/cuda": (".cu", ".cuh", ".h", ".cpp")}  # not the kit's own Python
    files = [f for d in SOURCES for f in sorted((ROOT / d).iterdir()) if f.is_file()
             and f.suffix in code.get(d, (".py", ".toml"))]
    for f in files + [ROOT / "observers" / "observers.toml"]:
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


class _OnlyTheDevicesPackages:
    """An import hook that refuses what the GPU host's image lacks (BOOMSTATE_KIT_STRICT=1):
    an import of the project's other modules, or of a package outside the standard library,
    numpy and msgpack, fails here as it would there."""

    def find_spec(self, name, path=None, target=None):
        top = name.split(".")[0]
        if top in sys.stdlib_module_names or top in ("numpy", "msgpack") or name in ALLOWED:
            return None
        raise ImportError(f"the device kit may not import {name!r}: the GPU host has only "
                          "the standard library, numpy and msgpack")


class Lines:
    """OUT/kit.jsonl, a JSON line per result, flushed as it is written."""

    def __init__(self, out: Path):
        out.mkdir(parents=True, exist_ok=True)
        self.path = out / "kit.jsonl"

    def __call__(self, stage: int, part: str, result: dict) -> dict:
        with open(self.path, "a") as f:
            f.write(json.dumps({"stage": stage, "part": part, **result}, default=str) + "\n")
        print(f"kit stage {stage} {part}: "
              + ("ok" if result.get("ok", True) else "FAILED") + f" {json.dumps(result)[:300]}",
              flush=True)
        return result


def library_path(choice: str) -> Path:
    from observers.cuda import binding

    return {"cuda": binding.CUDA_LIBRARY, "host": binding.HOST_LIBRARY}.get(choice,
                                                                           Path(choice))


class Kit:
    """The carried data and filters on a library, through the C API (observers.cuda.binding)."""

    def __init__(self, library: Path, kit_dir: Path = KIT_DIR):
        self.library = library
        self.data = dict(np.load(kit_dir / "kit.npz"))
        self.manifest = json.loads((kit_dir / "manifest.json").read_text())
        t = self.data["tuning"]
        self.method, self.threshold, self.rough, self.seed = int(t[0]), t[1], t[2], int(t[3])
        self.k = int(self.data["z"].shape[0])

    def arrays(self, steps: int, sensors: str | None = None, every_step: bool = False):
        """(u_hold, u_now, z, present, dt) of the first steps; present: the finite readings of
        the sensor set's channels (default the kit's set), or of all 16 sets in turn."""
        from appliance.core.channels import parse_sensor_set

        d = self.data
        m = d["mask"] if sensors is None else parse_sensor_set(sensors)
        present = d["finite"][:steps] & m[None, :]
        if every_step:
            sets = np.array([[(j >> c) & 1 for c in range(4)] for j in range(steps)], bool)
            present = d["finite"][:steps] & sets
        return (d["u_hold"][:steps], d["u_now"][:steps], d["z"][:steps].copy(),
                present.astype(np.uint8), d["dt"][:steps])

    def engine(self, n: int, seeds, library: Path | None = None, path: str = "block"):
        from observers.cuda import binding

        d = self.data
        e = binding.Engine(n, d["p"], d["qsd"], d["rinv"], d["bounds"], self.method,
                           self.threshold, self.rough, list(seeds), library=library or
                           self.library)
        e.set_path(path)
        return e

    def start(self):
        return self.data["long_1024.x0"], self.data["long_1024.sd0"]

    def run(self, engine, arrays, x0=None, sd0=None, reset: bool = True) -> dict:
        """One run of a single filter or a fleet (arrays with a leading filter axis): its
        outputs and each filter's counters (step, resamples, recoveries, divergences)."""
        if x0 is None:
            x0, sd0 = self.start()
        if reset:
            engine.reset(x0, sd0)
        lead = arrays[4].shape  # dt: (k,) or (filters, k)
        out = {"x": np.empty(lead + (4,)), "P": np.empty(lead + (4, 4)),
               "innov": np.empty(lead + (4,)), "nis": np.empty(lead), "ess": np.empty(lead),
               "derived": np.empty(lead + (8,)), "flags": np.empty(lead, np.uint8)}
        engine.run(*arrays, *out.values())
        out["counts"] = engine.st[:, :4].copy()
        out["sigma"] = np.sqrt(np.maximum(np.diagonal(out["P"], axis1=-2, axis2=-1), 0.0))
        return out


def compare(a: dict, b: dict, sigma: np.ndarray) -> dict:
    """How far run a is from run b: the largest state difference over b's sigma, the flags
    and the counters."""
    dev = np.abs(a["x"] - b["x"]) / np.maximum(sigma, 1e-12)
    worst = float(np.nanmax(dev)) if np.isfinite(a["x"]).all() else float("inf")
    same = bool(np.array_equal(a["flags"], b["flags"]))
    counts = bool(np.array_equal(np.ravel(a["counts"]), np.ravel(b["counts"])))
    return {"max_diff_over_sigma": worst, "flags_equal": same, "counts_equal": counts,
            "resamples": int(np.ravel(b["counts"])[1]),
            "ok": worst <= PARITY_SIGMA and same and counts}


def identical(a: dict, b: dict) -> bool:
    return all(np.array_equal(a[k], b[k], equal_nan=True) for k in a)


def _command(args: list[str], timeout: float = 30.0) -> str | None:
    """A tool's output (stdout and stderr), None where it is not installed."""
    if shutil.which(args[0]) is None:
        return None
    try:
        r = subprocess.run(args, capture_output=True, text=True, timeout=timeout)
    except (subprocess.TimeoutExpired, OSError) as e:
        return f"failed: {e}"
    return (r.stdout + r.stderr).strip()


def _smoke(kit: Kit, library: Path) -> dict:
    """A first launch: 20 steps of N = 1024, its estimates finite; or the error string."""
    try:
        r = kit.run(kit.engine(1024, [kit.seed], library), kit.arrays(20))
    except Exception as e:  # noqa: BLE001 (what the library says is the result)
        return {"ok": False, "error": str(e)}
    return {"ok": bool(np.isfinite(r["x"]).all()), "steps": 20}


def _load(library: Path) -> dict:
    from observers.cuda import binding

    try:
        lib = binding.load(library)
    except Exception as e:  # noqa: BLE001
        return {"ok": False, "library": str(library), "error": str(e)}
    devices = lib.bs_pf_device_count()
    why = lib.bs_pf_last_error().decode(errors="replace") if devices == 0 else ""
    return {"ok": True, "library": str(library), "backend": lib.bs_pf_backend().decode(),
            "devices": devices, "why_none": why,
            "device": lib.bs_pf_device_name().decode(errors="replace")}


def stage_environment(kit: Kit, emit, out: Path, choice: str) -> bool:
    emit(0, "python", {"python": sys.version.split()[0], "numpy": np.__version__,
                       "machine": platform.machine(), "cpus": os.cpu_count()})
    emit(0, "tools", {"nvidia_smi": _command(["nvidia-smi", "--query-gpu=name,driver_version,"
                                              "memory.total,compute_cap", "--format=csv"]),
                      "nvcc": _command(["nvcc", "--version"]),
                      "compute_sanitizer": shutil.which("compute-sanitizer")})
    digest = source_digest()
    emit(0, "references", {"ok": digest == kit.manifest["source_digest"], "digest": digest,
                           "carried": kit.manifest["source_digest"]})
    from observers.cuda.kit_device import build, build_for_this_gpu, makefile_flags

    host = emit(0, "host_library", _load(library_path("host")))
    if not host["ok"] and shutil.which("g++"):  # from another machine's glibc: built here
        (CUDA_DIR / "build").mkdir(exist_ok=True)
        host = emit(0, "host_library_built", build(
            ["g++", *makefile_flags()[0], "-o", "build/libboomstate_pf_host.so", "pf_host.cpp"],
            out, "host_build.txt"))
    lib = library_path(choice)
    loaded = emit(0, "library", _load(lib))
    first = emit(0, "first_launch", _smoke(kit, lib) if loaded["ok"] else {"ok": False})
    gpu = bool((_command(["nvidia-smi", "-L"]) or "").startswith("GPU"))
    if not first["ok"] and choice == "cuda" and gpu and shutil.which("nvcc"):
        built = emit(0, "built_here", build_for_this_gpu(out))
        if built["ok"]:  # a fresh process loads the new library: the first launch there
            r = subprocess.run([sys.executable, "-m", "observers.cuda.kit", "--smoke",
                                "--library", str(lib)], capture_output=True, text=True,
                               timeout=60, cwd=ROOT)
            first = emit(0, "first_launch_rebuilt", {"ok": r.returncode == 0,
                                                     "output": r.stdout[-1500:] + r.stderr[-1500:]})
    return bool(host["ok"] and first["ok"])


def _pair(kit: Kit, n: int, path: str, arrays, host: Path) -> tuple[dict, dict]:
    return (kit.run(kit.engine(n, [kit.seed], path=path), arrays),
            kit.run(kit.engine(n, [kit.seed], host, path), arrays))


def stage_host_parity(kit: Kit, emit, host: Path) -> bool:
    ok = True
    jumped = kit.arrays(600)
    jumped[2][300:305, 1] += 0.05  # s2 jumps 5 cm: no particle explains it, the weights collapse
    cases = (("block_1024", 1024, "block", kit.arrays(2000)),
             ("graph_2500_short_last_team", 2500, "graph", kit.arrays(800, every_step=True)),
             ("collapse_block_1500", 1500, "block", jumped),
             ("collapse_graph_1500", 1500, "graph", jumped))
    for name, n, path, arrays in cases:
        dev, ref = _pair(kit, n, path, arrays, host)
        r = compare(dev, ref, ref["sigma"])
        if name.startswith("collapse"):  # it did collapse, and was recovered
            r["recoveries"] = int(np.ravel(ref["counts"])[2])
            r["ok"] = r["ok"] and r["recoveries"] > 0
        ok &= emit(1, name, r)["ok"]
    seeds, sets = [0, 7, 2**63 + 5], ["gyro1,s2", "all", "s1,s2"]
    stack = [np.ascontiguousarray(np.stack(a)) for a in
             zip(*[kit.arrays(300, s) for s in sets], strict=True)]
    x0, sd0 = (np.tile(v, (3, 1)) for v in kit.start())
    fleet = kit.run(kit.engine(1024, seeds), stack, x0, sd0)
    singles = [kit.run(kit.engine(1024, [s]), [a[f] for a in stack]) for f, s in enumerate(seeds)]
    same = all(identical({k: fleet[k][f] for k in fleet}, {k: v[0] if k == "counts" else v
                                                          for k, v in one.items()})
               for f, one in enumerate(singles))
    ok &= emit(1, "fleet_of_3_is_3_singles", {"ok": same, "bit_for_bit": same})["ok"]
    arrays = kit.arrays(200)
    batch = kit.run(kit.engine(1024, [kit.seed]), arrays)
    live_engine = kit.engine(1024, [kit.seed])
    live_engine.reset(*kit.start())
    calls = [kit.run(live_engine, [a[k:k + 1] for a in arrays], reset=False)
             for k in range(200)]
    joined = {k: np.concatenate([c[k] for c in calls]) for k in batch if k != "counts"}
    same = identical(joined, {k: v for k, v in batch.items() if k != "counts"}) and \
        np.array_equal(calls[-1]["counts"], batch["counts"])
    return bool(ok & emit(1, "200_live_calls_are_one_batch", {"ok": same})["ok"])


def stage_numba_parity(kit: Kit, emit) -> bool:
    ok = True
    for case, n, path, steps in LONG:
        steps = steps or kit.k
        d = kit.data
        ref = {"x": d[f"{case}.x"], "flags": d[f"{case}.flags"], "counts": d[f"{case}.counts"]}
        t = time.perf_counter()
        run = kit.run(kit.engine(n, [kit.seed], path=path), kit.arrays(steps),
                      d[f"{case}.x0"], d[f"{case}.sd0"])
        r = compare(run, ref, d[f"{case}.sigma"])
        ok &= emit(3, case, {**r, "particles": n, "path": path, "steps": steps,
                             "seconds": time.perf_counter() - t})["ok"]
    return bool(ok)


def _stage(i: int, a: argparse.Namespace) -> bool:
    emit, kit = Lines(a.out), Kit(library_path(a.library), a.kit_dir)
    if i == 0:
        return stage_environment(kit, emit, a.out, a.library)
    if i == 1:
        return stage_host_parity(kit, emit, library_path("host"))
    if i == 3:
        return stage_numba_parity(kit, emit)
    from observers.cuda import kit_device

    if i == 2:
        return kit_device.stage_sanitizer(kit, emit, a.library)
    return kit_device.stage_timings(kit, emit)


def run_stages(a: argparse.Namespace) -> bool:
    """Each stage in a process of its own, under its limit and the kit's deadline."""
    emit, t0, ok = Lines(a.out), time.perf_counter(), True
    for i in a.stages:
        name, limit = STAGES[i]
        left = DEADLINE_S - (time.perf_counter() - t0)
        if left < 10:
            ok &= emit(i, "stage", {"ok": False, "name": name, "error": "no time left"})["ok"]
            continue
        cmd = [sys.executable, "-m", "observers.cuda.kit", "--stage", str(i), "--out",
               str(a.out), "--library", a.library, "--kit-dir", str(a.kit_dir)]
        t = time.perf_counter()
        try:
            rc = subprocess.run(cmd, cwd=ROOT, timeout=min(limit, left)).returncode
            res = {"ok": rc == 0, "rc": rc}
        except subprocess.TimeoutExpired:
            res = {"ok": False, "error": f"timed out after {min(limit, left):.0f} s"}
        ok &= emit(i, "stage", {**res, "name": name, "seconds": time.perf_counter() - t})["ok"]
    emit(-1, "kit", {"ok": ok, "stages": a.stages, "seconds": time.perf_counter() - t0})
    return ok


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m observers.cuda.kit", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path(os.environ.get("OUT") or KIT_DIR / "out"))
    ap.add_argument("--library", default="cuda", help="cuda, host or a library's path")
    ap.add_argument("--stages", default="0,1,2,3,4", help="which, e.g. 0,1,3")
    ap.add_argument("--kit-dir", type=Path, default=KIT_DIR)
    ap.add_argument("--stage", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--smoke", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--cut", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    a.stages = [int(s) for s in a.stages.split(",") if s.strip()]
    if os.environ.get("BOOMSTATE_KIT_STRICT") == "1":
        sys.meta_path.insert(0, _OnlyTheDevicesPackages())
    if a.smoke or a.cut:
        kit = Kit(library_path(a.library), a.kit_dir)
        if a.cut:
            from observers.cuda.kit_device import cut

            cut(kit)
            return 0
        r = _smoke(kit, library_path(a.library))
        print(json.dumps(r))
        return 0 if r["ok"] else 1
    if a.stage is not None:
        return 0 if _stage(a.stage, a) else 1
    return 0 if run_stages(a) else 1


if __name__ == "__main__":
    sys.exit(main())
