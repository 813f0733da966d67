"""The device kit's stages that need a GPU (observers/cuda/kit.py): the libraries built there
as observers/cuda/Makefile builds them (where the carried ones cannot run; no make needed),
compute-sanitizer on a cut of the check's paths, and the timings, each row a JSON line as it
is measured.

Timings are medians of three after a warm-up run of the same step count (the library sizes
its buffers and captures its graphs in the first): N = 1024 over the whole recording, 16,384
and 1,048,576 per step, fleets of 100 and 1,000 cranes of 1024 particles (each its own seed
and sensor set), the live per-sample call at 1024 and 1,048,576, and a live fleet of 1,000.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from observers.cuda.kit import CUDA_DIR, FLEET_SETS, ROOT, Kit, _command

#: (particles, path, steps; 0: the whole recording), fleets, live calls (particles, calls)
ROWS = ((1024, "block", 0), (16_384, "block", 2000), (16_384, "graph", 2000),
        (1_048_576, "graph", 300))
FLEETS = ((100, 2000), (1000, 1000))
LIVE = ((1024, 2000), (1_048_576, 200))
LIVE_FLEET = (1000, 200)


def makefile_flags() -> tuple[list[str], list[str]]:
    """The g++ flags (HOST_FLAGS) and nvcc flags of observers/cuda/Makefile: the kit builds as
    make does, on a host that may have no make."""
    text = (CUDA_DIR / "Makefile").read_text().replace("\\\n", " ")
    host = nvcc = None
    for line in text.splitlines():
        if line.startswith("HOST_FLAGS :="):
            host = line.split(":=", 1)[1].split()
        elif "$(NVCC)" in line and "pf_cuda.cu" in line:
            nvcc = line.split("$(NVCC)", 1)[1].split("$(CUDA_ARCH)")[0].split()
    if host is None or nvcc is None:
        raise RuntimeError(f"{CUDA_DIR / 'Makefile'}: no HOST_FLAGS or nvcc rule")
    return host, nvcc


def build(args: list[str], out: Path, report: str) -> dict:
    r = subprocess.run(args, capture_output=True, text=True, timeout=240, cwd=CUDA_DIR)
    (out / report).write_text(" ".join(args) + "\n" + r.stdout + r.stderr)
    return {"ok": r.returncode == 0, "report": report,
            "tail": (r.stdout + r.stderr)[-1500:] if r.returncode else ""}


def build_for_this_gpu(out: Path) -> dict:
    """nvcc on the host itself, for the GPU's own architecture; its ptxas report kept."""
    cap = (_command(["nvidia-smi", "--query-gpu=compute_cap", "--format=csv,noheader"]) or "")
    arch = cap.splitlines()[0].replace(".", "").strip() if cap else "90"
    arch = arch if arch.isdigit() else "90"
    (CUDA_DIR / "build").mkdir(exist_ok=True)
    r = build(["nvcc", *makefile_flags()[1], "-gencode", f"arch=compute_{arch},code=sm_{arch}",
                "-Xptxas", "-v", "-o", "build/libboomstate_pf.so", "pf_cuda.cu"], out, "ptxas.txt")
    return {**r, "arch": f"sm_{arch}"}


def cut(kit: Kit) -> None:
    """A 20-step cut of the check's paths, for compute-sanitizer: block, graph, a fleet and
    live calls; raises on a library error."""
    kit.run(kit.engine(1024, [kit.seed]), kit.arrays(20))
    kit.run(kit.engine(2500, [kit.seed], path="graph"), kit.arrays(20, every_step=True))
    stack = [np.ascontiguousarray(np.stack([a, a, a])) for a in kit.arrays(20)]
    kit.run(kit.engine(1024, [1, 2, 3]), stack, *(np.tile(v, (3, 1)) for v in kit.start()))
    live = kit.engine(1024, [kit.seed])
    live.reset(*kit.start())
    for k in range(5):
        kit.run(live, [a[k:k + 1] for a in kit.arrays(5)], reset=False)


def stage_sanitizer(kit: Kit, emit, choice: str) -> bool:
    tool = shutil.which("compute-sanitizer")
    if tool is None or kit.engine(16, [0]).kind != "cuda":
        emit(2, "skipped", {"ok": True, "why": "no compute-sanitizer" if tool is None
                            else "not the CUDA library"})
        return True
    ok = True
    for check in ("memcheck", "racecheck", "synccheck"):
        t = time.perf_counter()
        try:
            r = subprocess.run([tool, "--tool", check, "--error-exitcode", "9", "--print-limit",
                                "20", sys.executable, "-m", "observers.cuda.kit", "--cut",
                                "--library", choice], capture_output=True, text=True,
                               timeout=45, cwd=ROOT)
            res = {"ok": r.returncode == 0, "rc": r.returncode,
                   "output": (r.stdout + r.stderr)[-2000:]}
        except subprocess.TimeoutExpired:
            res = {"ok": False, "error": "timed out after 45 s"}
        ok &= emit(2, check, {**res, "seconds": time.perf_counter() - t})["ok"]
    return bool(ok)



def _median_run(kit: Kit, engine, arrays, x0=None, sd0=None) -> float:
    kit.run(engine, arrays, x0, sd0)  # the warm-up: buffers sized, graphs captured
    times = []
    for _ in range(3):
        t = time.perf_counter()
        kit.run(engine, arrays, x0, sd0)
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def _fleet_arrays(kit: Kit, filters: int, steps: int):
    per_set = [kit.arrays(steps, s) for s in FLEET_SETS]
    return [np.ascontiguousarray(np.stack([per_set[f % len(per_set)][i]
                                           for f in range(filters)]))
            for i in range(5)]


def _live(kit: Kit, engine, filters: int, calls: int) -> dict:
    x0, sd0 = kit.start()
    engine.reset(np.tile(x0, (filters, 1)), np.tile(sd0, (filters, 1)))
    arrays = kit.arrays(calls) if filters == 1 else _fleet_arrays(kit, filters, calls)
    lat = np.empty(calls)
    for k in range(calls):
        one = [a[k:k + 1] if filters == 1 else a[:, k:k + 1] for a in arrays]  # step k
        t = time.perf_counter()
        kit.run(engine, one, reset=False)
        lat[k] = time.perf_counter() - t
    lat = lat[min(20, calls // 10):] * 1e6
    return {"p50_us": float(np.median(lat)), "p99_us": float(np.percentile(lat, 99)),
            "max_us": float(lat.max()), "calls": calls}


def stage_timings(kit: Kit, emit) -> bool:
    rows = {}
    for n, path, steps in ROWS:
        steps = steps or kit.k
        s = _median_run(kit, kit.engine(n, [kit.seed], path=path), kit.arrays(steps))
        rows[(n, path)] = emit(4, "row", {"particles": n, "path": path, "steps": steps,
                                          "seconds": s, "us_per_step": s / steps * 1e6,
                                          "recording_s": s / steps * kit.k})
    fleets = []
    for filters, steps in FLEETS:
        x0, sd0 = (np.tile(v, (filters, 1)) for v in kit.start())
        engine = kit.engine(1024, [1000 + f for f in range(filters)])
        s = _median_run(kit, engine, _fleet_arrays(kit, filters, steps), x0, sd0)
        fleets.append(emit(4, "fleet", {"filters": filters, "particles": 1024, "steps": steps,
                                        "seconds": s, "us_per_step": s / steps * 1e6}))
    for n, calls in LIVE:
        emit(4, "live", {"particles": n, **_live(kit, kit.engine(n, [kit.seed]), 1, calls)})
    filters, calls = LIVE_FLEET
    live_fleet = emit(4, "live_fleet", {"filters": filters, "particles": 1024, **_live(
        kit, kit.engine(1024, [1000 + f for f in range(filters)]), filters, calls)})
    inf = {"recording_s": np.inf, "us_per_step": np.inf}
    emit(4, "targets", {
        "n1024_recording_le_0_25_s": rows.get((1024, "block"), inf)["recording_s"] <= 0.25,
        "n1m_step_le_1_ms": rows.get((1_048_576, "graph"), inf)["us_per_step"] <= 1000.0,
        "fleet_1000_keeps_up_at_1khz": fleets[-1]["us_per_step"] <= 1000.0,
        "live_fleet_1000_p99_le_1_ms": live_fleet["p99_us"] <= 1000.0})
    return True
