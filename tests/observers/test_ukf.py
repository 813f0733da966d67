import math
from pathlib import Path

import numpy as np
import pytest
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
from scipy.stats import chi2

from appliance.core.channels import format_sensor_set, parse_sensor_set
from appliance.recording.files import load
from observers.estimate import estimate, prepare, rmse
from observers.kernels import ukf as K
from observers.kernels import ukf_work as W
from observers.model import dynamics as m
from observers.model import layout as L
from observers.tuning import UkfTuning, load_tuning
from observers.ukf import Ukf
from tests.reference import ukf_step_numpy

REFERENCE = Path(__file__).resolve().parents[2] / "recordings" / "cycle-40s.mcap"
BOUNDS = np.array([-0.42, 1.59, -2.96, -0.024, 1.0] + [-0.42, 1.59, -2.96, -0.024] * 2)
START = np.array([math.radians(15), 0.0, math.radians(-100), 0.0])


def weights(alpha, beta=2.0, kappa=0.0, n=4):
    lam = alpha**2 * (n + kappa) - n
    return np.array([lam / (n + lam), lam / (n + lam) + 1 - alpha**2 + beta,
                     1 / (2 * (n + lam)), math.sqrt(n + lam)])


#: the kernel's augmented-state map with nothing augmented (the crane's 4 states alone)
NO_AUG = np.full(W.NA, -1, dtype=np.int64)


def work():
    return (np.zeros((3, W.NSIG, W.NMAX)), np.zeros((6, W.NMAX, W.NMAX)),
            np.zeros((W.NV, W.NMAX)), np.zeros((1, 4)))


def random_case(rng):
    Q = np.diag(rng.uniform(0.2, 5.0, 4) * [1e-6, 1e-3, 1e-6, 1e-3])
    R = np.diag(rng.uniform(0.5, 2.0, 4) * [1e-4, 1e-4, 2e-3, 2e-3]) ** 2
    x = START + rng.normal(0, [0.1, 0.02, 0.1, 0.02])
    P = np.diag(rng.uniform(0.5, 2.0, 4) * [1e-3, 1e-4, 1e-3, 1e-4])
    return Q, R, x, P


@pytest.mark.parametrize("alpha,tol", [(1.0, 1e-9), (0.1, 1e-9), (1e-3, 1e-7)])
@pytest.mark.parametrize("method", [m.EULER, m.RK4])
def test_equals_filterpy(p, alpha, tol, method):
    """Same f, h, sigma points, Q, R and masks: our kernel equals filterpy's UKF. Measured
    worst relative differences over the 1000 steps: 7e-13 (alpha 1), 4e-12 (0.1), 1.6e-8
    (1e-3, where the sigma weights reach 1e6 and rounding in either filter sets the floor)."""
    rng = np.random.default_rng(int(alpha * 1000) + method)
    Q, R, x0, P0 = random_case(rng)
    dt = 1e-3
    fx = lambda s, dt, u: np.array(m.step_scalar(*s, *u, dt, p, method))  # noqa: E731

    def hx_for(mask):
        def hx(s):
            z = np.empty(4)
            m.measure(s, p, z)
            return z[mask]
        return hx

    fp = UnscentedKalmanFilter(4, 4, dt, hx_for(np.ones(4, bool)), fx,
                               MerweScaledSigmaPoints(4, alpha, 2.0, 0.0))
    fp.x, fp.P, fp.Q = x0.copy(), P0.copy(), Q * dt
    x, P = x0.copy(), P0.copy()
    sig, mats, vecs, innov = work()
    w = weights(alpha)
    truth = x0.copy()
    worst = 0.0
    for _ in range(1000):
        u = np.array([48e5, 30e5, 30e5, 47e5]) + rng.normal(0, 2e5, 4)
        truth = np.array(m.step_scalar(*truth, *u, dt, p, method))
        z = np.empty(4)
        m.measure(truth, p, z)
        z += rng.normal(0, np.sqrt(np.diag(R)))
        mask = rng.random(4) < 0.6
        flags, _ = K.ukf_step(m.CRANE, x, P, u, z, mask, dt, p, Q, R, w, BOUNDS, method,
                              NO_AUG, sig, mats, vecs, innov, 0)
        assert flags & K.FLAG_DIVERGED == 0
        fp.predict(u=u)
        if mask.any():
            fp.update(z[mask], R=R[np.ix_(mask, mask)], hx=hx_for(mask))
        worst = max(worst, np.abs(x - fp.x).max() / np.abs(fp.x).max(),
                    np.abs(P - fp.P).max() / np.abs(fp.P).max())
    assert worst < tol


def test_sensor_set_changing_every_step_equals_rebuilt_h(p):
    rng = np.random.default_rng(11)
    Q, R, x0, P0 = random_case(rng)
    dt, alpha = 1e-3, 0.5
    x, P = x0.copy(), P0.copy()
    xr, Pr = x0.copy(), P0.copy()
    sig, mats, vecs, innov = work()

    def f(s):
        return np.array(m.step_scalar(*s, 48e5, 30e5, 30e5, 47e5, dt, p, m.EULER))

    def h(s):
        z = np.empty(4)
        m.measure(s, p, z)
        return z

    u = np.array([48e5, 30e5, 30e5, 47e5])
    for k in range(16 * 20):
        mask = np.array([(k >> b) & 1 for b in range(4)], dtype=bool)  # every set, in turn
        z = h(x0) + rng.normal(0, 1e-3, 4)
        K.ukf_step(m.CRANE, x, P, u, z, mask, dt, p, Q, R, weights(alpha), BOUNDS, m.EULER,
                   NO_AUG, sig, mats, vecs, innov, 0)
        xr, Pr = ukf_step_numpy(f, h, xr, Pr, Q * dt, R, z, mask, alpha, 2.0, 0.0)
        assert np.abs(x - xr).max() < 1e-10 * np.abs(xr).max()
        assert np.abs(P - Pr).max() < 1e-9 * np.abs(Pr).max()  # relative to P's scale
        assert np.isnan(innov[0][~mask]).all() and np.isfinite(innov[0][mask]).all()


def test_linear_model_equals_kalman_filter():
    rng = np.random.default_rng(5)
    A = np.eye(4) + 0.05 * rng.normal(size=(4, 4))
    B = 0.1 * rng.normal(size=(4, 4))
    C = rng.normal(size=(4, 4))
    p_lin = np.concatenate([A.ravel(), B.ravel(), C.ravel()])
    Q = np.diag(rng.uniform(0.01, 0.1, 4))
    R = np.diag(rng.uniform(0.1, 1.0, 4))
    x, P = rng.normal(size=4), np.eye(4)
    xk, Pk = x.copy(), P.copy()
    sig, mats, vecs, innov = work()
    for _ in range(200):
        u = rng.normal(size=4)
        z = rng.normal(size=4)
        mask = rng.random(4) < 0.7
        _, nis = K.ukf_step(m.LINEAR, x, P, u, z, mask, 1.0, p_lin, Q, R, weights(0.7), BOUNDS,
                            0, NO_AUG, sig, mats, vecs, innov, 0)
        xk = A @ xk + B @ u
        Pk = A @ Pk @ A.T + Q
        if mask.any():
            H = C[mask]
            S = H @ Pk @ H.T + R[np.ix_(mask, mask)]
            Kk = Pk @ H.T @ np.linalg.inv(S)
            y = z[mask] - H @ xk
            assert nis == pytest.approx(y @ np.linalg.solve(S, y), rel=1e-9)
            xk = xk + Kk @ y
            Pk = (np.eye(4) - Kk @ H) @ Pk
        assert np.allclose(x, xk, rtol=1e-10, atol=1e-10)
        assert np.allclose(P, Pk, rtol=1e-10, atol=1e-10)


@pytest.fixture(scope="module")
def reference():
    return load(REFERENCE)


@pytest.fixture(scope="module")
def tuning():
    return load_tuning()


def test_covariance_stays_spd_for_all_16_sensor_sets(params, tuning, reference):
    for bits in range(16):
        mask = np.array([(bits >> b) & 1 for b in range(4)], dtype=bool)
        ukf = Ukf(params, tuning)
        run = estimate(ukf, reference.sensors, mask)
        assert np.isfinite(run.x).all() and np.isfinite(run.P).all(), bits
        assert np.array_equal(run.P, np.swapaxes(run.P, 1, 2)), bits
        assert np.linalg.eigvalsh(run.P[::50]).min() > 0, bits
        assert ukf.divergences == 0, bits
        assert (run.flags & K.FLAG_PREDICT_ONLY != 0).all() == (bits == 0)


def test_nees_lies_in_the_chi_square_band(p):
    """Monte Carlo on the observer's own model with matching noise: the filter is consistent."""
    runs, steps, dt = 30, 1500, 1e-3
    tune = UkfTuning(alpha=0.5, beta=2.0, kappa=0.0, integrator="euler",
                     q=(1e-8, 1e-4, 1e-8, 1e-4), r_sigma=(1e-4, 1e-4, 2e-3, 2e-3),
                     p0_sigma=(0.01, 0.01, 0.01, 0.01))
    Q, R = tune.Q(), tune.R()
    f1, f2 = m.holding_forces(START[0], START[2], p)
    hold = [(f1 + 30e5 * p[L.AREA_B]) / p[L.AREA_A], 30e5, 30e5,
            (30e5 * p[L.AREA_A] - f2) / p[L.AREA_B]]
    u = np.tile(np.add(hold, [0.5e5, 0.0, 0.0, -0.3e5]), (steps, 1))  # a gentle motion
    nees = np.zeros((runs, steps))
    for r in range(runs):
        rng = np.random.default_rng(100 + r)
        x = START.copy()
        xs, zs = np.empty((steps, 4)), np.empty((steps, 4))
        for k in range(steps):
            if k:
                x = np.array(m.step_scalar(*x, *u[k - 1], dt, p, m.EULER))
                x += rng.multivariate_normal(np.zeros(4), Q * dt)
            xs[k] = x
            zk = np.empty(4)
            m.measure(x, p, zk)
            zs[k] = zk + rng.normal(0, np.sqrt(np.diag(R)))
        ukf = Ukf.__new__(Ukf)
        Ukf.__init__(ukf, _Params(p), tune)
        ukf.reset(START + rng.normal(0, 0.01, 4), np.diag(np.full(4, 1e-4)))
        dts = np.full(steps, dt)
        dts[0] = 0.0
        out = ukf.run(np.vstack([u[:1], u[:-1]]), u, zs, np.ones((steps, 4), bool), dts)
        err = out.x - xs
        nees[r] = np.einsum("ki,kij,kj->k", err, np.linalg.inv(out.P), err)
    mean = nees[:, 100:].mean(axis=0)  # after the initial transient
    lo, hi = chi2.ppf([0.025, 0.975], 4 * runs) / runs
    inside = np.mean((mean > lo) & (mean < hi))
    assert inside > 0.9, (inside, mean.mean())
    assert 3.5 < mean.mean() < 4.5


class _Params:
    """A stand-in CraneParams for a ready parameter vector."""

    def __init__(self, p):
        self._p = p

    def vector(self):
        return self._p.copy()


def test_whole_run_equals_per_sample_calls(params, tuning, reference):
    s = reference.sensors[:3000]
    mask = parse_sensor_set("gyro1,s2")
    a, b = Ukf(params, tuning), Ukf(params, tuning)
    run = estimate(a, s, mask)
    u_hold, u_now, z, present, dt = prepare(s, mask)
    b.use_sensors(mask)  # as estimate() does: augmented with what gyro1,s2 observes
    assert b.names == a.names and len(a.names) == 4
    b.start(z[0], present[0], u_now[0])
    for k in range(s.shape[0]):
        b.step(u_hold[k], z[k], present[k], dt[k])
        assert np.array_equal(b.x, run.x[k]) and np.array_equal(b.P, run.P[k])
        assert np.array_equal(b.xa[4:] * b.unit, run.augmented[k, 0, [0, 1, 2, 3]])



def test_failed_cholesky_is_repaired_and_counted(params, tuning):
    ukf = Ukf(params, tuning)
    P = np.diag([1e-4, 1e-4, 1e-4, 1e-4])
    P[0, 1] = P[1, 0] = 1.0000001e-4  # indefinite by a hair
    ukf.reset(START, P)
    z = np.array([1.0, 1.5, 0.0, 0.0])
    flags, _ = ukf.step(np.array([48e5, 30e5, 30e5, 47e5]), z, np.ones(4, bool), 1e-3)
    assert flags & K.FLAG_REPAIRED and not flags & K.FLAG_DIVERGED
    assert ukf.repairs == 1 and np.isfinite(ukf.x).all()
    assert np.linalg.eigvalsh(ukf.P).min() > 0


def test_non_finite_input_is_flagged_not_propagated(params, tuning):
    ukf = Ukf(params, tuning)
    ukf.reset(START, np.diag([1e-4] * 4))
    before = ukf.x.copy()
    flags, nis = ukf.step(np.array([np.inf, 30e5, 30e5, 47e5]), np.zeros(4),
                          np.zeros(4, bool), 1e-3)
    assert flags & K.FLAG_DIVERGED and math.isnan(nis)
    assert np.array_equal(ukf.x, before) and ukf.divergences == 1


def test_a_gap_is_predicted_across_in_one_step(params, tuning, reference):
    s = np.delete(reference.sensors[:2000], np.arange(1000, 1200))
    u_hold, u_now, z, present, dt = prepare(s, parse_sensor_set("all"))
    assert dt[1000] == pytest.approx(0.201) and dt[999] == pytest.approx(0.001)
    ukf = Ukf(params, tuning)
    ukf.start(z[0], present[0], u_now[0])
    ukf.run(u_hold[:1000], u_now[:1000], z[:1000], present[:1000], dt[:1000])
    before = np.diag(ukf.P).copy()
    flags, _ = ukf.step(u_hold[1000], z[1000], np.zeros(4, bool), dt[1000])
    assert flags & K.FLAG_PREDICT_ONLY
    grown = np.diag(ukf.P) - before
    assert np.all(grown >= np.array(tuning.q) * 0.201 * 0.99)  # one step of the gap's length


def test_accuracy_on_the_reference_recording(params, tuning, reference):
    hard = rmse(estimate(Ukf(params, tuning), reference.sensors,
                         parse_sensor_set("gyro1,s2")), reference.truth)
    # the paper's UKF: theta1 0.2174 rad, theta2 0.0203 rad, omega2 0.1401 rad/s
    assert hard["theta1"] < 0.2174 and hard["theta2"] < 0.0203 and hard["omega2"] < 0.1401
    full = rmse(estimate(Ukf(params, tuning), reference.sensors, parse_sensor_set("all")),
                reference.truth)
    assert full["theta1"] < 1e-3 and full["theta2"] < 1e-3
    assert full["omega1"] < 0.01 and full["omega2"] < 0.01


@pytest.mark.parametrize("text,mask", [("gyro1,s2", [0, 1, 1, 0]), ("all", [1, 1, 1, 1]),
                                       ("none", [0, 0, 0, 0]), (" s1 , gyro2", [1, 0, 0, 1])])
def test_sensor_sets(text, mask):
    assert parse_sensor_set(text).tolist() == [bool(b) for b in mask]
    assert parse_sensor_set(format_sensor_set(parse_sensor_set(text))).tolist() == [
        bool(b) for b in mask]


def sigma_points_case(rng, dst):
    """A random estimate and its sigma points (gamma 1.7) in sig[dst], L in mats[ML]."""
    _, _, x, P = random_case(rng)
    sig, mats, vecs, _ = work()
    mats[K.MS, :4, :4] = P
    assert W._chol(mats, W.MS, W.ML, 4)
    K._sigma_points(x, mats, sig, dst, 1.7)
    return x, sig, mats, vecs


def test_shared_geometry_predict_equals_stepping_each_point(p):
    """The predict from the centre's geometry turned per column = each point stepped on its
    own (cos and sin of its angle afresh), to rounding."""
    rng = np.random.default_rng(3)
    for _ in range(50):
        x, sig, mats, vecs = sigma_points_case(rng, K.SX)
        u = np.array([48e5, 30e5, 30e5, 47e5]) + rng.normal(0, 2e5, 4)
        K.centre_geometry(x, p, vecs)
        K._predict_euler_shared(u, 1e-3, p, BOUNDS, sig, mats, 1.7, vecs, NO_AUG, 4)
        for s in range(9):
            one = m.end_stops(*m.propagate(m.CRANE, *sig[K.SX, s, :4], u, 1e-3, p, m.EULER), BOUNDS)
            np.testing.assert_allclose(sig[K.SXF, s, :4], one, rtol=1e-14, atol=1e-14)


def test_shared_geometry_predict_with_every_unknown_equals_stepping_each_point(p):
    """The same with all seven unknowns (the lumped forces, the payload, the gyro biases and
    the wear, the rods sliding so that the wear acts): the shared Euler step equals each
    point stepped on its own (_predict_each, which holds the wear's friction as a force over
    the step), to rounding."""
    from observers import augment as A
    rng = np.random.default_rng(5)
    aug = A.index_map(A.NAMES)
    n = W.N + len(A.NAMES)
    for _ in range(20):
        x = np.concatenate([START + rng.normal(0, [0.05, 0.02, 0.05, 0.02]),
                            np.array([0.15, -0.08, 1.2, 1.0, -2.0, 1.5, 0.3])
                            + rng.normal(0, 0.1, 7)])
        a = rng.normal(size=(n, n)) * 0.01
        sig, mats, vecs, _ = work()
        mats[K.MS, :n, :n] = a @ a.T + np.diag([1e-4] * 4 + [1e-2] * 7)
        assert W._chol(mats, W.MS, W.ML, n)
        K._sigma_points(x, mats, sig, K.SX, 1.7)
        u = np.array([48e5, 30e5, 30e5, 47e5]) + rng.normal(0, 2e5, 4)
        K.centre_geometry(x, p, vecs)
        K._predict_euler_shared(u, 1e-3, p, BOUNDS, sig, mats, 1.7, vecs, aug, n)
        shared = sig[K.SXF, :2 * n + 1, :n].copy()
        K._predict_each(m.CRANE, u, 1e-3, p, BOUNDS, m.EULER, aug, sig, 2 * n + 1, n)
        np.testing.assert_allclose(shared, sig[K.SXF, :2 * n + 1, :n], rtol=1e-12, atol=1e-12)
        assert np.abs(shared[0, [1, 3]] - x[[1, 3]]).max() > 0.0  # the rates moved


def test_shared_geometry_measurements_equal_h_of_each_point(p):
    rng = np.random.default_rng(4)
    for _ in range(50):
        x, sig, mats, vecs = sigma_points_case(rng, K.SXF)
        present = np.flatnonzero(rng.random(4) < 0.7)
        vecs[K.VIDX, :present.size] = present
        K._observe_crane(x, mats, sig, vecs, present.size, 1.7, p, NO_AUG)
        for s in range(9):
            for a, c in enumerate(present):
                want = m.observe(m.CRANE, *sig[K.SXF, s, :4], c, p)
                assert abs(sig[K.SZ, s, a] - want) <= 1e-15 * abs(want) + 1e-15, (s, c)


def test_whole_run_derived_outputs_equal_the_model_s(params, tuning, reference):
    """A run's derived outputs come from the geometry its steps share; model.derived computes
    them from the state afresh."""
    u_hold, u_now, z, present, dt = prepare(reference.sensors[:2000], parse_sensor_set("all"))
    ukf = Ukf(params, tuning)
    ukf.start(z[0], present[0], u_now[0])
    run = ukf.run(u_hold, u_now, z, present, dt)
    want = np.empty(m.ND)
    for k in range(0, 2000, 7):
        m.derived(run.x[k], u_now[k], ukf.p, want)
        np.testing.assert_allclose(run.derived[k], want, rtol=1e-13, atol=1e-12)
