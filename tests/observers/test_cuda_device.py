"""The CUDA kernels themselves, on a GPU: these run only where one is present (they skip,
saying so, elsewhere; the shared code is checked on every machine by test_cuda_host.py, and
`boomstate bench --gpu` is the full device check with timings)."""

from pathlib import Path

import numpy as np
import pytest

from appliance.core.channels import parse_sensor_set
from appliance.recording.files import load
from observers.cuda import binding
from observers.estimate import prepare
from observers.pf import ParticleFilter
from observers.tuning import load_pf_tuning

REFERENCE = Path(__file__).resolve().parents[2] / "recordings" / "cycle-40s.mcap"

pytestmark = pytest.mark.skipif(
    not binding.gpu_available(),
    reason="no NVIDIA GPU here (or the CUDA library is not built): the kernel tests need one; "
           "the shared host/device code is tested by test_cuda_host.py")


@pytest.fixture(scope="module")
def arrays():
    rec = load(REFERENCE)
    return prepare(rec.sensors[:3000], parse_sensor_set("gyro1,s2"))


def run(pf, arrays):
    u_hold, u_now, z, present, dt = arrays
    pf.start(z[0], present[0], u_now[0])
    return pf.run(u_hold, u_now, z, present, dt)


@pytest.mark.parametrize("path", ["block", "graph"])
def test_gpu_follows_the_cpu_filter(params, arrays, path):
    tuning = load_pf_tuning().as_the_gpu_runs()
    cpu = run(ParticleFilter(params, tuning, particles=1024, backend="serial"), arrays)
    gpu_pf = ParticleFilter(params, tuning, particles=1024, backend="cuda")
    gpu_pf.engine.set_path(path)
    gpu = run(gpu_pf, arrays)
    assert np.max(np.abs(gpu.x - cpu.x) / np.maximum(cpu.sigma, 1e-12)) < 0.05
    assert gpu_pf.divergences == 0


def test_live_calls_continue_a_run(params, arrays):
    tuning = load_pf_tuning().as_the_gpu_runs()
    a = ParticleFilter(params, tuning, particles=1024, backend="cuda")
    b = ParticleFilter(params, tuning, particles=1024, backend="cuda")
    u_hold, u_now, z, present, dt = (x[:200] for x in arrays)
    ra = run(a, (u_hold, u_now, z, present, dt))
    b.start(z[0], present[0], u_now[0])
    for k in range(200):
        b.step(u_hold[k], z[k], present[k], dt[k])
    assert np.array_equal(b.x, ra.x[-1])


def test_resampling_keeps_every_particle(params, arrays):
    """After resampling, the set is N particles drawn from the old set (no row left unset)."""
    tuning = load_pf_tuning().as_the_gpu_runs().with_values(resample_threshold=1.0, roughening=0.0)
    pf = ParticleFilter(params, tuning, particles=4096, backend="cuda")
    run(pf, tuple(x[:50] for x in arrays))
    X = pf.X
    assert np.all(np.isfinite(X)) and np.all(X[:, 0] != 0.0)
    np.testing.assert_allclose(pf.weights(), 1.0 / 4096)
