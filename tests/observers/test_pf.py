"""The particle filter: Philox, normals, resampling, the linear known answer, reproducibility,
weights over whole runs, collapse recovery, accuracy on the reference recording."""

from pathlib import Path

import numba
import numpy as np
import pytest
from scipy.special import ndtri

from appliance.core.channels import parse_sensor_set
from appliance.core.errors import ConfigError
from appliance.recording.files import load
from observers.estimate import prepare, rmse
from observers.kernels import pf as K
from observers.kernels.pf_tools import resample_indices
from observers.kernels.philox import normal, philox4x32
from observers.kernels.resample import RESIDUAL, STRATIFIED, SYSTEMATIC
from observers.model.dynamics import LINEAR
from observers.pf import ParticleFilter
from observers.tuning import load_pf_tuning, load_tuning
from observers.ukf import Ukf
from tests.files import edited_copy

ROOT = Path(__file__).resolve().parents[2]
REFERENCE = ROOT / "recordings" / "cycle-40s.mcap"
TUNING_FILE = ROOT / "observers" / "observers.toml"
U64 = np.uint64


@pytest.mark.parametrize("ctr, key, expected", [
    ((0, 0, 0, 0), (0, 0), (0x6627E8D5, 0xE169C58D, 0xBC57AC4C, 0x9B00DBD8)),
    ((0xFFFFFFFF,) * 4, (0xFFFFFFFF,) * 2, (0x408F276D, 0x41C83B0E, 0xA20BC7C6, 0x6D5451FD)),
    ((0x243F6A88, 0x85A308D3, 0x13198A2E, 0x03707344), (0xA4093822, 0x299F31D0),
     (0xD16CFE09, 0x94FDCCEB, 0x5001E420, 0x24126EA1)),
])
def test_philox_matches_the_published_known_answers(ctr, key, expected):
    got = philox4x32(*(U64(c) for c in ctr), *(U64(k) for k in key))
    assert tuple(int(w) for w in got) == expected


@numba.njit
def _normals(words, out):
    for i in range(words.shape[0]):
        out[i] = normal(words[i])


def test_normal_is_the_inverse_cdf_of_the_word():
    words = np.concatenate([np.random.default_rng(1).integers(0, 2**32, 100_000, np.uint64),
                            np.array([0, 1, 2**31 - 1, 2**31, 2**32 - 1], np.uint64)])
    out = np.empty(words.size)
    _normals(words, out)
    ref = ndtri((words.astype(np.float64) + 0.5) * 2.0**-32)
    assert np.max(np.abs(out - ref) / np.maximum(np.abs(ref), 1e-12)) < 1e-14
    assert abs(out[:100_000].mean()) < 0.01 and abs(out[:100_000].std() - 1) < 0.01


def _offspring(scheme, w, step):
    idx = np.empty(w.size, np.int64)
    resample_indices(scheme, w, U64(7), U64(step), idx)
    return idx


@pytest.mark.parametrize("scheme", [SYSTEMATIC, STRATIFIED, RESIDUAL])
def test_resampling_expected_offspring_is_n_times_weight(scheme):
    rng = np.random.default_rng(3)
    n = 600  # three blocks, the last one partial
    w = rng.exponential(size=n) ** 3
    w[rng.random(n) < 0.2] = 0.0
    expected = n * w / w.sum()
    reps = 1500
    counts = np.zeros(n)
    for step in range(reps):
        idx = _offspring(scheme, w, step)
        assert idx.min() >= 0 and idx.max() < n
        if scheme != RESIDUAL:  # residual puts the floor(N w) copies first
            assert np.all(np.diff(idx) >= 0)
        c = np.bincount(idx, minlength=n)
        assert c.sum() == n and np.all(c[w == 0] == 0)
        if scheme == SYSTEMATIC:  # systematic gives floor or ceil of N w to every particle
            assert np.all((c >= np.floor(expected) - 1e-9) & (c <= np.ceil(expected) + 1e-9))
        if scheme == RESIDUAL:
            assert np.all(c >= np.floor(expected) - 1e-9)
        counts += c
    mean = counts / reps
    # each count has variance <= N w (1 - w) / ... < expected + 1/4: a 5-sigma band
    assert np.all(np.abs(mean - expected) <= 5 * np.sqrt((expected + 0.25) / reps))


@pytest.mark.parametrize("n", [100, 1024, 1000])
def test_systematic_resampling_of_uniform_weights_is_the_identity(n):
    for w in (np.ones(n), np.full(n, 1.0 / n)):
        assert np.array_equal(_offspring(SYSTEMATIC, w, 11), np.arange(n))


def _linear_problem(rng, steps):
    A = np.eye(4) + 0.02 * rng.normal(size=(4, 4))
    B = 0.1 * rng.normal(size=(4, 4))
    C = rng.normal(size=(4, 4))
    q = rng.uniform(0.01, 0.05, 4)
    r = rng.uniform(0.2, 0.5, 4)
    x = np.zeros(4)
    us, zs, masks = [], [], []
    for _ in range(steps):
        u = rng.normal(size=4)
        x = A @ x + B @ u + rng.normal(size=4) * np.sqrt(q)
        us.append(u)
        zs.append(C @ x + rng.normal(size=4) * np.sqrt(r))
        masks.append(rng.random(4) < 0.6)
    return A, B, C, q, r, np.array(us), np.array(zs), np.array(masks)


def _kalman(A, B, C, q, r, us, zs, masks, P0):
    """Closed-form Kalman filter: posterior means (k, 4) and the mean posterior sigma."""
    x, P = np.zeros(4), P0.copy()
    out, sig = [], []
    for u, z, m in zip(us, zs, masks, strict=True):
        x = A @ x + B @ u
        P = A @ P @ A.T + np.diag(q)
        if m.any():
            H = C[m]
            S = H @ P @ H.T + np.diag(r[m])
            Kg = P @ H.T @ np.linalg.inv(S)
            x = x + Kg @ (z[m] - H @ x)
            P = (np.eye(4) - Kg @ H) @ P
        out.append(x)
        sig.append(np.sqrt(np.diag(P)).mean())
    return np.array(out), float(np.mean(sig))


def test_linear_gaussian_pf_mean_converges_to_the_kalman_filter(params):
    rng = np.random.default_rng(2)
    steps = 60
    A, B, C, q, r, us, zs, masks = _linear_problem(rng, steps)
    P0 = 0.5 * np.eye(4)
    kf, kf_sigma = _kalman(A, B, C, q, r, us, zs, masks, P0)
    tuning = load_pf_tuning().with_values(q=tuple(q), r_sigma=tuple(np.sqrt(r)),
                                          resample_threshold=0.5, roughening=0.0)
    ns = np.array([256, 1024, 4096, 16384, 65536])
    errors = []
    for n in ns:
        errs = []
        for seed in range(4):
            pf = ParticleFilter(params, tuning, particles=int(n), seed=seed)
            pf.model, pf.p = LINEAR, np.concatenate([A.ravel(), B.ravel(), C.ravel()])
            pf.reset(np.zeros(4), P0)
            run = pf.run(us, us, zs, masks, np.ones(steps))  # dt = 1: Q per step is q
            errs.append(np.sqrt(np.mean((run.x - kf) ** 2)))
        errors.append(np.mean(errs))
    # Monte Carlo error ~ N^-1/2 (measured slope -0.47 over N = 256 .. 262144)
    slope = np.polyfit(np.log(ns), np.log(errors), 1)[0]
    assert -0.7 < slope < -0.35, (slope, errors)
    assert errors[-1] < 0.1 * kf_sigma, (errors, kf_sigma)


def _reference():
    rec = load(REFERENCE)
    return rec, prepare(rec.sensors, parse_sensor_set("gyro1,s2"))


def _run(params, tuning, arrays, n, seed=0, backend="serial", steps=None):
    u_hold, u_now, z, present, dt = (a[:steps] for a in arrays)
    pf = ParticleFilter(params, tuning, particles=n, seed=seed, backend=backend)
    pf.start(z[0], present[0], u_now[0])
    return pf, pf.run(u_hold, u_now, z, present, dt)


def _same(a, b):
    return all(np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True)
               for f in ("x", "P", "innovation", "nis", "ess", "flags", "derived"))


def test_same_seed_same_bits_and_thread_count_does_not_matter(params):
    _, arrays = _reference()
    tuning = load_pf_tuning().with_values(roughening=0.1)
    _, ref = _run(params, tuning, arrays, 700, seed=5, steps=1500)
    _, again = _run(params, tuning, arrays, 700, seed=5, steps=1500)
    _, other = _run(params, tuning, arrays, 700, seed=6, steps=1500)
    assert _same(ref, again) and not _same(ref, other)
    assert np.any(ref.flags & K.FLAG_RESAMPLED)
    for threads in (1, 2):  # the serial backend is one thread
        pf = ParticleFilter(params, tuning, particles=700, seed=5, backend="parallel")
        pf.threads = min(threads, numba.config.NUMBA_NUM_THREADS)
        u_hold, u_now, z, present, dt = (a[:1500] for a in arrays)
        pf.start(z[0], present[0], u_now[0])
        assert _same(ref, pf.run(u_hold, u_now, z, present, dt))


@pytest.mark.parametrize("scheme", ["stratified", "residual"])
def test_other_schemes_track_and_reproduce(params, scheme):
    rec, arrays = _reference()
    tuning = load_pf_tuning().with_values(resampling=scheme, resample_threshold=1.0)
    _, a = _run(params, tuning, arrays, 256, steps=3000)
    _, b = _run(params, tuning, arrays, 256, backend="parallel", steps=3000)
    assert _same(a, b) and np.all(a.flags & K.FLAG_RESAMPLED)
    assert np.sqrt(np.mean((a.x[:, 2] - rec.truth["theta2"][:3000]) ** 2)) < 1e-3


def test_per_sample_calls_equal_the_whole_run(params):
    _, arrays = _reference()
    u_hold, u_now, z, present, dt = arrays
    tuning = load_pf_tuning()
    _, whole = _run(params, tuning, arrays, 300, steps=400)
    pf = ParticleFilter(params, tuning, particles=300)
    pf.start(z[0], present[0], u_now[0])
    for k in range(400):
        flags, nis = pf.step(u_hold[k], z[k], present[k], dt[k])
        assert np.array_equal(pf.x, whole.x[k]) and np.array_equal(pf.P, whole.P[k])
        assert flags == whole.flags[k] and (nis == whole.nis[k] or np.isnan(nis))


def test_weights_are_finite_and_normalised_every_step_for_every_sensor_set(params):
    rec = load(REFERENCE)
    tuning = load_pf_tuning()
    for code in range(16):
        mask = np.array([(code >> b) & 1 for b in range(4)], dtype=bool)
        u_hold, u_now, z, present, dt = prepare(rec.sensors, mask)  # the whole 40 s
        pf = ParticleFilter(params, tuning, particles=128)
        pf.start(z[0], present[0], u_now[0])
        for k in range(z.shape[0]):
            pf.step(u_hold[k], z[k], present[k], dt[k])
            w = np.exp(pf.lw - pf.fs[0])  # the kernel's own normaliser, not renormalised
            assert abs(w.sum() - 1.0) < 1e-9 and 1.0 <= pf.ess <= 128 * (1 + 1e-12), (code, k)
            if k % 16 == 0:  # the rest every 16th step (NaN weights already fail the sum)
                assert np.all(np.isfinite(pf.x)) and np.array_equal(pf.P, pf.P.T)
                assert np.all(np.diag(pf.P) >= 0.0)
                eig = np.linalg.eigvalsh(pf.P)  # PSD up to rounding (an impoverished cloud,
                assert eig.min() >= -1e-9 * eig.max() - 1e-18, (code, k, eig)  # or at a stop)
                assert np.all(np.abs(pf.X[:, [1, 3]]) <= pf.bounds[4])
        assert pf.divergences == 0


def test_weight_collapse_is_recovered_and_counted(params):
    rec, arrays = _reference()
    u_hold, u_now, z, present, dt = (a[:200] for a in arrays)
    pf = ParticleFilter(params, load_pf_tuning(), particles=512)
    x0 = np.array([rec.truth["theta1"][0], 0.0, rec.truth["theta2"][0] + 0.3, 0.0])
    pf.reset(x0, np.diag([1e-4, 1e-4, 1e-8, 1e-4]))  # confidently wrong: s2 is 40 mm off
    run = pf.run(u_hold, u_now, z, present, dt)
    assert run.flags[0] & K.FLAG_RECOVERED and pf.recoveries >= 1
    assert np.all(np.isfinite(run.x))
    assert abs(run.x[-1, 2] - rec.truth["theta2"][199]) < 2e-3


def test_accuracy_at_1024_particles_against_the_ukf_and_the_paper(params):
    rec, arrays = _reference()
    _, run = _run(params, load_pf_tuning(), arrays, 1024, backend="auto")
    pf_rmse = rmse(run, rec.truth)
    ukf = Ukf(params, load_tuning())
    u_hold, u_now, z, present, dt = arrays
    ukf.start(z[0], present[0], u_now[0])
    ukf_rmse = rmse(ukf.run(u_hold, u_now, z, present, dt), rec.truth)
    for s in pf_rmse:
        assert pf_rmse[s] <= 1.5 * ukf_rmse[s], (s, pf_rmse, ukf_rmse)
    paper = {"theta1": 0.2684, "theta2": 0.0212, "omega2": 0.1448}
    assert all(pf_rmse[s] <= v for s, v in paper.items())


def test_bad_particle_filter_settings_name_the_problem(params, tmp_path):
    with pytest.raises(ConfigError, match="particle count"):
        ParticleFilter(params, load_pf_tuning(), particles=3)
    with pytest.raises(ConfigError, match="backend"):
        ParticleFilter(params, load_pf_tuning(), backend="gpu")
    bad = edited_copy(TUNING_FILE, tmp_path, 'resampling = "systematic"',
                      'resampling = "multinomial"')
    with pytest.raises(ConfigError, match=r"pf\.resampling"):
        load_pf_tuning(bad)
    bad = edited_copy(TUNING_FILE, tmp_path, "resample_threshold = 0.5",
                      "resample_threshold = 2")
    with pytest.raises(ConfigError, match=r"pf\.resample_threshold"):
        load_pf_tuning(bad)


@numba.njit
def _rotation_walk(n, seed):
    np.random.seed(seed)
    th = 0.3
    c, s = np.cos(th), np.sin(th)
    worst = 0.0
    for _ in range(n):
        d = np.random.normal() * 3e-3  # a step at 0.5 rad/s plus a roughening jitter
        th += d
        c, s = K.rotate(c, s, d, th)
        worst = max(worst, abs(c - np.cos(th)), abs(s - np.sin(th)))
    return worst, abs(c * c + s * s - 1.0)


def test_rotated_cosines_stay_on_the_angle_over_an_hour_of_steps():
    worst, norm = _rotation_walk(3_600_000, 1)
    assert worst < 1e-13 and norm < 1e-15
