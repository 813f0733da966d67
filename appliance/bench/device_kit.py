"""``make device-kit``: what the device check (observers/cuda/kit.py) carries to a GPU host that
has no package index and no numba: the reference recording's arrays, the filter's setup (the
model's vectors, the tuning as the CUDA library runs it, the start of each case) and the
numba filter's results on them, as observers/cuda/build/kit/kit.npz, so that nothing there
compiles numba or reads an MCAP file.

Run as ``python -m appliance.bench.device_kit [DIR]`` in the project's venv.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from observers.cuda.kit import KIT_DIR, LONG, SENSORS, source_digest


def _reference(params, tuning, arrays, n: int, steps: int) -> dict:
    """The numba filter (one thread: the block sums in a fixed order) from the first sample:
    its start and its run."""
    from observers.pf import ParticleFilter

    u_hold, u_now, z, present, dt = (a[:steps] for a in arrays)
    pf = ParticleFilter(params, tuning, particles=n, backend="serial")
    pf.start(z[0], present[0], u_now[0])
    x0, sd0 = pf.x.copy(), np.sqrt(np.diag(pf.P))
    run = pf.run(u_hold, u_now, z, present, dt)
    return {"x0": x0, "sd0": sd0, "x": run.x, "sigma": run.sigma, "flags": run.flags,
            "counts": np.array([pf.steps, pf.resamples, pf.recoveries, pf.divergences])}


def prepare(out_dir: Path = KIT_DIR) -> Path:
    """Write kit.npz and manifest.json into out_dir; returns the npz's path."""
    from appliance.core.channels import parse_sensor_set
    from appliance.recording.files import load
    from appliance.recording.reference import reference_recording
    from observers.estimate import prepare as prepare_arrays
    from observers.model.params import load_params
    from observers.pf import ParticleFilter
    from observers.tuning import load_pf_tuning

    params, tuning = load_params(), load_pf_tuning().as_the_gpu_runs()
    rec = load(reference_recording())
    arrays = prepare_arrays(rec.sensors, parse_sensor_set(SENSORS))
    u_hold, u_now, z, present, dt = arrays
    probe = ParticleFilter(params, tuning, particles=16, backend="serial")
    data = {
        "p": probe.p, "qsd": probe.qsd, "rinv": probe.rinv, "bounds": probe.bounds,
        "tuning": np.array([tuning.method, tuning.resample_threshold, tuning.roughening,
                            tuning.seed]),
        "u_hold": u_hold, "u_now": u_now, "z": z, "finite": np.isfinite(z),
        "mask": parse_sensor_set(SENSORS), "dt": dt,
    }
    for case, n, _, steps in LONG:
        ref = _reference(params, tuning, arrays, n, steps or z.shape[0])
        data.update({f"{case}.{k}": v for k, v in ref.items()})
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "kit.npz"
    np.savez_compressed(path, **data)
    manifest = {"source_digest": source_digest(), "sensors": SENSORS,
                "steps": int(z.shape[0]),
                "long": [{"case": c, "particles": n, "path": p, "steps": s or int(z.shape[0])}
                         for c, n, p, s in LONG]}
    (out_dir / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    return path


if __name__ == "__main__":
    target = prepare(Path(sys.argv[1]) if len(sys.argv) > 1 else KIT_DIR)
    print(f"device kit: {target} ({target.stat().st_size / 1e6:.1f} MB)")
