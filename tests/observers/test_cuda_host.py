"""The CUDA particle filter's shared code, compiled for the host (observers/cuda/pf_host.cpp):
its model, likelihood and Philox against the numba kernels, and the whole filter through the
observer against the numba filter. The same source is what the GPU runs; the kernels
themselves are checked on a GPU (test_cuda_device.py, `boomstate bench --gpu`)."""

import ctypes
import re
from pathlib import Path

import numpy as np
import pytest

from appliance.core.channels import parse_sensor_set
from appliance.core.errors import ConfigError, ObserverError
from appliance.recording.files import load
from drivers.twin.source import TwinSettings, simulate
from observers.cuda import binding
from observers.estimate import prepare
from observers.kernels.philox import draw, normal, philox4x32
from observers.model import layout as L
from observers.model.dynamics import EULER, HEUN, RK4, deriv, derived, step
from observers.model.geometry import lift_angle, lift_length, tilt_angle, tilt_length
from observers.pf import ParticleFilter
from observers.tuning import load_pf_tuning
from tests.cuda_host import host_library

ROOT = Path(__file__).resolve().parents[2]
CUDA_DIR = ROOT / "observers" / "cuda"
REFERENCE = ROOT / "recordings" / "cycle-40s.mcap"
U64 = np.uint64
D = ctypes.POINTER(ctypes.c_double)
U32 = ctypes.POINTER(ctypes.c_uint32)


@pytest.fixture(scope="module")
def host_lib():
    """The host build (made here if `make` has not made it yet)."""
    lib = binding.load(host_library())
    lib.bsh_step.argtypes = [D, D, ctypes.c_int, ctypes.c_double, D, ctypes.c_int, D]
    lib.bsh_deriv.argtypes = [D, D, ctypes.c_int, D, D]
    lib.bsh_geometry.argtypes = [D, ctypes.c_int, D, D]
    lib.bsh_derived.argtypes = [D, D, ctypes.c_int, D, D]
    lib.bsh_angles.argtypes = [D, D, ctypes.c_int, D, D]
    lib.bsh_loglik.argtypes = [D, ctypes.c_int, D, ctypes.POINTER(ctypes.c_uint8), D, D, D]
    lib.bsh_philox.argtypes = [U32, U32, U32]
    lib.bsh_draw.argtypes = [ctypes.c_uint64, ctypes.c_uint64, ctypes.c_uint32,
                             ctypes.c_uint32, U32]
    lib.bsh_normals.argtypes = [U32, ctypes.c_int, D]
    return lib


@pytest.fixture
def host_backend(monkeypatch, host_lib):
    """ParticleFilter(backend="cuda") runs on the host build."""
    monkeypatch.setenv("BOOMSTATE_CUDA_LIB", str(binding.HOST_LIBRARY))


def ptr(a, kind=D):
    return a.ctypes.data_as(kind)


def states(rng, k):
    """Random states over the crane's working range, and pressures."""
    x = np.column_stack([rng.uniform(-0.3, 1.2, k), rng.normal(0, 0.3, k),
                         rng.uniform(-2.6, -0.3, k), rng.normal(0, 0.3, k)])
    u = rng.uniform(1e6, 2e7, (k, 4))
    return np.ascontiguousarray(x), np.ascontiguousarray(u)


def test_parameter_indices_match_the_layout():
    text = (CUDA_DIR / "crane.cuh").read_text()
    names = re.search(r"enum \{\s*(GRAV.*?)NP_USED", text, re.S).group(1)
    names = [n.strip() for n in names.replace("\n", " ").split(",") if n.strip()]
    for i, name in enumerate(names):
        assert getattr(L, name) == i, name


def test_philox_is_bit_exact(host_lib):
    rng = np.random.default_rng(1)
    for _ in range(2000):
        c = rng.integers(0, 2**32, 4, dtype=np.uint64)
        k = rng.integers(0, 2**32, 2, dtype=np.uint64)
        out = np.zeros(4, np.uint32)
        host_lib.bsh_philox(ptr(c.astype(np.uint32), U32), ptr(k.astype(np.uint32), U32),
                            ptr(out, U32))
        assert out.tolist() == [int(w) for w in philox4x32(*c, *k)]
    for seed, stepno, particle, stream in [(0, 0, 0, 0), (2**64 - 1, 2**40 + 3, 70000, 4),
                                           (12345, 99, 1023, 1)]:
        out = np.zeros(4, np.uint32)
        host_lib.bsh_draw(seed, stepno, particle, stream, ptr(out, U32))
        assert out.tolist() == [int(w) for w in draw(U64(seed), U64(stepno), particle, stream)]


def test_normals_equal_numba(host_lib):
    rng = np.random.default_rng(2)
    words = np.concatenate([rng.integers(0, 2**32, 20000, dtype=np.uint64),
                            [0, 1, 2**31, 2**32 - 1]]).astype(np.uint32)
    out = np.empty(len(words))
    host_lib.bsh_normals(ptr(words, U32), len(words), ptr(out))
    want = np.array([normal(U64(w)) for w in words])
    np.testing.assert_allclose(out, want, rtol=1e-15, atol=0)


@pytest.mark.parametrize("method", [EULER, HEUN, RK4])
def test_model_step_equals_numba(host_lib, p, method):
    x, u = states(np.random.default_rng(3 + method), 300)
    out = np.empty_like(x)
    host_lib.bsh_step(ptr(x), ptr(u), len(x), 1e-3, ptr(p), method, ptr(out))
    want = np.empty(4)
    for i in range(len(x)):
        step(x[i], u[i], 1e-3, p, method, want)
        np.testing.assert_allclose(out[i], want, rtol=1e-12, atol=1e-12)


def test_derivative_geometry_and_outputs_equal_numba(host_lib, p):
    x, u = states(np.random.default_rng(4), 300)
    d, g, dv = np.empty_like(x), np.empty((len(x), 8)), np.empty((len(x), 8))
    host_lib.bsh_deriv(ptr(x), ptr(u), len(x), ptr(p), ptr(d))
    host_lib.bsh_geometry(ptr(x), len(x), ptr(p), ptr(g))
    host_lib.bsh_derived(ptr(x), ptr(u), len(x), ptr(p), ptr(dv))
    want = np.empty(8)
    for i in range(len(x)):
        np.testing.assert_allclose(d[i], deriv(*x[i], *u[i], p), rtol=1e-12, atol=1e-12)
        s1, j1 = lift_length(x[i, 0], p)
        s2, j2 = tilt_length(x[i, 2], p)
        np.testing.assert_allclose(g[i, [2, 3, 6, 7]], [s1, j1, s2, j2], rtol=1e-12)
        np.testing.assert_allclose(g[i, [0, 1, 4, 5]], [np.cos(x[i, 0]), np.sin(x[i, 0]),
                                                        np.cos(x[i, 2]), np.sin(x[i, 2])])
        derived(x[i], u[i], p, want)
        np.testing.assert_allclose(dv[i], want, rtol=1e-12, atol=1e-12)
    s1 = np.array([lift_length(t, p)[0] for t in x[:, 0]])
    s2 = np.array([tilt_length(t, p)[0] for t in x[:, 2]])
    angles = np.empty((len(x), 2))
    host_lib.bsh_angles(ptr(s1), ptr(s2), len(x), ptr(p), ptr(angles))
    np.testing.assert_allclose(angles[:, 0], [lift_angle(s, p) for s in s1], rtol=1e-12)
    np.testing.assert_allclose(angles[:, 1], [tilt_angle(s, p) for s in s2], rtol=1e-12)


def test_log_likelihood_equals_a_direct_sum(host_lib, p):
    x, _ = states(np.random.default_rng(5), 200)
    rinv = 1.0 / np.array([1e-4, 1e-4, 2e-3, 2e-3]) ** 2
    z = np.array([1.1, 1.6, 0.01, -0.02])
    for mask in ([1, 1, 1, 1], [0, 1, 1, 0], [0, 0, 0, 0]):
        m = np.array(mask, np.uint8)
        out = np.empty(len(x))
        host_lib.bsh_loglik(ptr(x), len(x), ptr(z), ptr(m, ctypes.POINTER(ctypes.c_uint8)),
                            ptr(p), ptr(rinv), ptr(out))
        h = np.column_stack([[lift_length(t, p)[0] for t in x[:, 0]],
                             [tilt_length(t, p)[0] for t in x[:, 2]], x[:, 1],
                             x[:, 1] + x[:, 3]])
        want = -0.5 * (((h - z) ** 2 * rinv) * m).sum(axis=1)
        np.testing.assert_allclose(out, want, rtol=1e-9, atol=1e-9)


@pytest.fixture(scope="module")
def reference_arrays():
    rec = load(REFERENCE)
    return rec.sensors[:3000]


def run_both(filters, arrays):
    """Each filter started on the first sample and run over all of them: their runs."""
    u_hold, u_now, z, present, dt = arrays
    runs = []
    for f in filters:
        f.start(z[0], present[0], u_now[0])
        runs.append(f.run(u_hold, u_now, z, present, dt))
    return runs


def masks_changing_every_step(k):
    """Every one of the 16 sensor sets, one after the other."""
    return np.array([[(j >> c) & 1 for c in range(4)] for j in range(k)], bool)


@pytest.mark.parametrize("n", [256, 1024])
def test_whole_filter_equals_the_numba_filter(host_backend, params, reference_arrays, n):
    """The same algorithm and streams: with one block of 256 (the numba filter's sums in the
    same order) the very same bits; with 1024 (four blocks summed in another order) the same
    to rounding, with the sensor set changing at every step."""
    tuning = load_pf_tuning().as_the_gpu_runs()
    s = reference_arrays
    u_hold, u_now, z, present, dt = prepare(s, np.ones(4, bool))
    present = present & masks_changing_every_step(len(s))
    cpu = ParticleFilter(params, tuning, particles=n, backend="serial")
    gpu_code = ParticleFilter(params, tuning, particles=n, backend="cuda")
    assert gpu_code.engine.kind == "host"
    a, b = run_both((cpu, gpu_code), (u_hold, u_now, z, present, dt))
    assert np.array_equal(a.flags, b.flags)
    assert (cpu.steps, cpu.resamples, cpu.recoveries) == (gpu_code.steps, gpu_code.resamples,
                                                          gpu_code.recoveries)
    if n == 256:
        for name in ("x", "P", "innovation", "nis", "ess", "derived"):
            assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name
    else:
        assert np.max(np.abs(a.x - b.x) / np.maximum(a.sigma, 1e-9)) < 1e-6
        np.testing.assert_allclose(b.P, a.P, rtol=1e-6, atol=1e-18)
    np.testing.assert_allclose(gpu_code.X, cpu.X, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(gpu_code.weights(), cpu.weights(), rtol=1e-6, atol=1e-12)


def test_live_steps_equal_one_run(host_backend, params, reference_arrays):
    """The per-sample call continues the same filter as a whole-run call."""
    tuning = load_pf_tuning().as_the_gpu_runs()
    s = reference_arrays[:400]
    u_hold, u_now, z, present, dt = prepare(s, parse_sensor_set("gyro1,s2"))
    whole = ParticleFilter(params, tuning, particles=256, backend="cuda")
    live = ParticleFilter(params, tuning, particles=256, backend="cuda")
    for f in (whole, live):
        f.start(z[0], present[0], u_now[0])
    run = whole.run(u_hold, u_now, z, present, dt)
    for k in range(len(s)):
        live.step(u_hold[k], z[k], present[k], dt[k])
    assert np.array_equal(live.x, run.x[-1]) and np.array_equal(live.P, run.P[-1])
    assert live.steps == whole.steps == len(s)


def test_a_fleet_is_independent_filters(host_lib, params, reference_arrays):
    """Three filters in one handle (their own seeds and sensor sets) give what three
    handles of one filter give."""
    tuning = load_pf_tuning().as_the_gpu_runs()
    s = reference_arrays[:300]
    probe = ParticleFilter(params, tuning, particles=64, backend="serial")
    seeds, sets = [0, 7, 2**63 + 5], ["gyro1,s2", "all", "s1"]
    arrays = [prepare(s, parse_sensor_set(m)) for m in sets]
    common = (64, probe.p, probe.qsd, probe.rinv, probe.bounds, tuning.method,
              tuning.resample_threshold, tuning.roughening)
    fleet = binding.Engine(*common, seeds, library=binding.HOST_LIBRARY)
    x0, sd0 = np.zeros((3, 4)), np.full((3, 4), 0.05)
    x0[:, 0], x0[:, 2] = 0.3, -1.7
    fleet.reset(x0, sd0)
    k = len(s)
    stack = [np.stack([a[i] for a in arrays]) for i in range(5)]
    out = [np.empty((3, k, 4)), np.empty((3, k, 4, 4)), np.empty((3, k, 4)), np.empty((3, k)),
           np.empty((3, k)), np.empty((3, k, 8)), np.empty((3, k), np.uint8)]
    fleet.run(*stack, *out)
    for f in range(3):
        one = binding.Engine(*common, [seeds[f]], library=binding.HOST_LIBRARY)
        one.reset(x0[f], sd0[f])
        single = [np.empty(a.shape[1:], a.dtype) for a in out]
        one.run(*[a[f] for a in stack], *single)
        for a, b in zip(out, single, strict=True):
            assert np.array_equal(a[f], b, equal_nan=True)
        assert np.array_equal(one.st[0], fleet.st[f])
        one.close()
    fleet.close()


def test_bad_arguments_are_named(host_lib, params):
    tuning = load_pf_tuning().as_the_gpu_runs()
    probe = ParticleFilter(params, tuning, particles=64, backend="serial")
    args = (probe.p, probe.qsd, probe.rinv, probe.bounds, tuning.method, 0.5, 0.1, [0])
    with pytest.raises(ObserverError, match="particle count 8"):
        binding.Engine(8, *args, library=binding.HOST_LIBRARY)
    with pytest.raises(ObserverError, match="resample threshold"):
        binding.Engine(64, *args[:5], 1.5, 0.1, [0], library=binding.HOST_LIBRARY)
    with pytest.raises(ObserverError, match="not built"):
        binding.load(CUDA_DIR / "build" / "no-such-library.so")
    with pytest.raises(ObserverError, match="the 9 of start.joint_bounds, got 5"):
        binding.Engine(64, *args[:3], probe.bounds[:5], *args[4:], library=binding.HOST_LIBRARY)


def test_backends_are_picked_and_refused_clearly(params, monkeypatch):
    tuning = load_pf_tuning().as_the_gpu_runs()
    monkeypatch.setattr(binding, "gpu_available", lambda: False)
    assert ParticleFilter(params, tuning, particles=64, backend="auto").backend == "serial"
    assert ParticleFilter(params, tuning, particles=4096, backend="cpu").backend in (
        "serial", "parallel")
    with pytest.raises(ConfigError, match="unknown particle filter backend"):
        ParticleFilter(params, tuning, particles=64, backend="opencl")
    stratified = tuning.with_values(resampling="stratified")
    monkeypatch.setenv("BOOMSTATE_CUDA_LIB", str(binding.HOST_LIBRARY))
    with pytest.raises(ConfigError, match="systematically"):
        ParticleFilter(params, stratified, particles=64, backend="cuda")
    monkeypatch.setenv("BOOMSTATE_CUDA_LIB", str(CUDA_DIR / "build" / "missing.so"))
    with pytest.raises(ObserverError, match="not built"):
        ParticleFilter(params, tuning, particles=64, backend="cuda")


def team_case(host_lib, params, reference_arrays, particles: int, steps: int):
    """The numba filter and the host build's (teams set with bsh_set_team) on the first steps
    of the reference, all channels with the set changing every step: (cpu, cuda, arrays)."""
    host_lib.bsh_set_team.argtypes = [ctypes.c_void_p, ctypes.c_int]
    tuning = load_pf_tuning().as_the_gpu_runs()
    s = reference_arrays[:steps]
    u_hold, u_now, z, present, dt = prepare(s, np.ones(4, bool))
    present = present & masks_changing_every_step(len(s))
    return (ParticleFilter(params, tuning, particles=particles, backend="serial"),
            ParticleFilter(params, tuning, particles=particles, backend="cuda"),
            (u_hold, u_now, z, present, dt))


@pytest.mark.parametrize("threads", [4, 7])
def test_a_team_of_threads_is_the_same_filter(host_backend, host_lib, params,
                                              reference_arrays, threads):
    """The team logic a CUDA block runs (segments of particles per member, the scan of their
    weights, resampling ranges read from one table of offsets, rank 0 writing between
    syncs) with several members, here host threads: 7 gives uneven segments. The same filter
    as the numba one to rounding: a resampling range off by one particle would not be."""
    cpu, team, arrays = team_case(host_lib, params, reference_arrays, 1000, 1500)
    assert host_lib.bsh_set_team(team.engine.handle, threads) == 0
    a, b = run_both((cpu, team), arrays)
    assert np.array_equal(a.flags, b.flags) and cpu.resamples == team.resamples > 100
    assert np.max(np.abs(a.x - b.x) / np.maximum(a.sigma, 1e-9)) < 1e-6
    np.testing.assert_allclose(np.sort(team.X, axis=0), np.sort(cpu.X, axis=0), rtol=1e-9,
                               atol=1e-12)
    assert host_lib.bsh_set_team(team.engine.handle, 0) == -1


@pytest.mark.parametrize("threads", [1, 4])
def test_the_graph_path_is_the_same_filter(host_backend, host_lib, params, reference_arrays,
                                           threads):
    """The large-N path's eight phases (pf_graph.cuh), run team after team as the GPU runs
    them block after block: 2,500 particles make three teams, the last one short, so the
    offsets between teams and the resampling ranges that cross them are exercised."""
    cpu, graph, arrays = team_case(host_lib, params, reference_arrays, 2500, 800)
    graph.engine.set_path("graph")
    assert graph.engine.path == "graph"
    assert host_lib.bsh_set_team(graph.engine.handle, threads) == 0
    a, b = run_both((cpu, graph), arrays)
    assert np.array_equal(a.flags, b.flags) and cpu.resamples == graph.resamples > 50
    assert np.max(np.abs(a.x - b.x) / np.maximum(a.sigma, 1e-9)) < 1e-6
    for name in ("innovation", "nis", "ess", "derived"):
        np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=1e-6, atol=1e-12,
                                   err_msg=name)
    np.testing.assert_allclose(np.sort(graph.X, axis=0), np.sort(cpu.X, axis=0), rtol=1e-9,
                               atol=1e-12)
    assert graph.steps == 800


@pytest.mark.parametrize("path, threads", [("block", 1), ("block", 3), ("graph", 2)])
def test_weight_collapse_is_recovered_the_same_way(host_backend, host_lib, params,
                                                   reference_arrays, path, threads):
    """A measurement far off every particle (a cylinder sensor jumping by 5 cm) collapses the
    weights: the redraw around the measurement, and what follows, as in the numba filter."""
    host_lib.bsh_set_team.argtypes = [ctypes.c_void_p, ctypes.c_int]
    tuning = load_pf_tuning().as_the_gpu_runs()
    s = reference_arrays[:600].copy()
    s["s2"][300:305] += 0.05
    u_hold, u_now, z, present, dt = prepare(s, parse_sensor_set("gyro1,s2"))
    cpu = ParticleFilter(params, tuning, particles=1500, backend="serial")
    other = ParticleFilter(params, tuning, particles=1500, backend="cuda")
    other.engine.set_path(path)
    assert host_lib.bsh_set_team(other.engine.handle, threads) == 0
    a, b = run_both((cpu, other), (u_hold, u_now, z, present, dt))
    assert cpu.recoveries > 0 and (cpu.recoveries, cpu.resamples) == (other.recoveries,
                                                                     other.resamples)
    assert np.array_equal(a.flags, b.flags)
    np.testing.assert_allclose(b.x, a.x, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("sensor_set", ["all", "gyro1,s2"])
def test_a_joint_on_its_stop_is_held_as_in_the_numba_filter(host_backend, params, sensor_set):
    """A boom lowered onto its stop and 17 mm past the stroke's nominal end (seed 1003, a
    400 kg log: test_end_stops), the crane's four states as the GPU runs them, from 1.5 s
    before: the very same bits, flags and counters (one block of 256); with the lift's slack
    (s1 measured) and without it (the library takes the sensor set's bounds)."""
    sensors, _ = simulate(TwinSettings(seed=1003, payload_kg=400.0, duration_s=28.0))
    window = sensors[22_900:27_900]
    tuning = load_pf_tuning().as_the_gpu_runs()
    mask = parse_sensor_set(sensor_set)
    arrays = prepare(window, mask)
    cpu = ParticleFilter(params, tuning, particles=256, backend="serial")
    lib = ParticleFilter(params, tuning, particles=256, backend="cuda")
    assert lib.engine.kind == "host"
    for f in (cpu, lib):
        f.use_sensors(mask)
    assert cpu.bounds[0] < cpu.bounds[5] if mask[0] else cpu.bounds[0] == cpu.bounds[5]
    a, b = run_both((cpu, lib), arrays)
    assert np.array_equal(a.flags, b.flags)
    assert (cpu.steps, cpu.resamples, cpu.recoveries) == (lib.steps, lib.resamples,
                                                          lib.recoveries)
    for name in ("x", "P", "nis", "ess"):
        assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name
    if mask[0]:
        assert np.any(a.x[:, 0] < cpu.bounds[5] - 0.05)  # past the nominal end


def test_every_filter_s_state_in_one_call_is_each_one_s(host_lib, params, reference_arrays):
    """bs_pf_states (one copy from a GPU for a whole fleet) gives what bs_pf_state gives
    filter by filter."""
    tuning = load_pf_tuning().as_the_gpu_runs()
    probe = ParticleFilter(params, tuning, particles=64, backend="serial")
    arrays = prepare(reference_arrays[:50], parse_sensor_set("gyro1,s2"))
    fleet = binding.Engine(64, probe.p, probe.qsd, probe.rinv, probe.bounds, tuning.method,
                           tuning.resample_threshold, tuning.roughening, [1, 2, 3, 4],
                           library=binding.HOST_LIBRARY)
    fleet.reset(np.tile([0.3, 0.0, -1.7, 0.0], (4, 1)), np.full((4, 4), 0.05))
    k = 50
    stack = [np.ascontiguousarray(np.stack([a] * 4)) for a in arrays]
    stack[4][2] *= 0.5  # one filter's steps differ: its scalars do
    out = [np.empty((4, k, 4)), np.empty((4, k, 4, 4)), np.empty((4, k, 4)), np.empty((4, k)),
           np.empty((4, k)), np.empty((4, k, 8)), np.empty((4, k), np.uint8)]
    fleet.run(*stack, *out)
    st, fs = np.zeros(5, np.int64), np.zeros(10)
    for f in range(4):
        assert host_lib.bs_pf_state(fleet.handle, f, binding._ptr(st, binding._I64),
                                    binding._ptr(fs, binding._D)) == 0
        assert np.array_equal(fleet.st[f], st) and np.array_equal(fleet.fs[f], fs)
    assert not np.array_equal(fleet.fs[2], fleet.fs[0])
    fleet.close()
