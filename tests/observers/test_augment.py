"""The augmented UKF: what it augments per sensor set, against filterpy, and what it gives a
user: a payload that converges after a step, sigmas that cover the errors, a mismatch flag."""

import dataclasses
import math

import numpy as np
import pytest
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from appliance.core.channels import parse_sensor_set
from appliance.evaluate.metrics import coverage, nees
from drivers.twin.conditions import payload_at
from drivers.twin.source import TwinSettings, simulate
from observers import augment as A
from observers.estimate import estimate
from observers.kernels import ukf as K
from observers.kernels import ukf_work as W
from observers.model import dynamics as m
from observers.model import layout as L
from observers.model.geometry import lift_length_cs, tilt_length_cs
from observers.model.params import load_params
from observers.observability import analyse
from observers.protocol import FLAG_MISMATCH
from observers.tuning import load_tuning
from observers.ukf import Ukf

SETS = ("all", "gyro1,s2", "s1,s2", "gyro1,gyro2", "s2,gyro1,gyro2")


@pytest.fixture(scope="module")
def twin_10s():
    return simulate(TwinSettings(seed=7, duration_s=10.0))


@pytest.mark.parametrize("sensor_set", SETS)
def test_choice_is_what_the_observability_analysis_sees(twin_10s, sensor_set):
    """choose() augments exactly the unknowns the Gramian analysis sees with that set, but
    the cylinders' wear where an angle is unmeasured (the torque balance's ridge: see
    augment.choose)."""
    sensors, truth = twin_10s
    mask = parse_sensor_set(sensor_set)
    seen = analyse(truth, sensors, load_params(), mask, window_s=2.0, every_s=2.0)["seen"]
    assert seen["wear_1"] and seen["wear_2"]
    ridge = set() if mask[0] and mask[1] else {"wear_1", "wear_2"}
    assert set(A.choose(mask)) == {n for n, yes in seen.items() if yes} - ridge


def test_index_map_places_the_unknowns_after_the_crane_state():
    aug = A.index_map(("bias_gyro1", "force_1", "payload_kg", "wear_2"))
    assert aug.tolist() == [4, -1, 5, 6, -1, -1, 7]
    assert A.index_map(()).tolist() == [-1] * W.NA
    with pytest.raises(ValueError, match="unknown augmented state"):
        A.index_map(("mass",))


def test_a_sensor_switched_off_keeps_what_both_sets_estimate():
    """all -> gyro1,s2 (gyro2 off): the payload, the forces and gyro1's bias keep their
    estimates and covariance, gyro2's bias and the wear (taken with both angles measured) are
    dropped; back on, they restart from their priors."""
    ukf = Ukf(load_params(), load_tuning())
    ukf.reset(np.array([0.2, 0.01, -1.5, 0.0]), np.diag([1e-4, 1e-5, 1e-4, 1e-5]))
    ukf.use_sensors(parse_sensor_set("all"))
    assert ukf.names == A.NAMES
    rng = np.random.default_rng(0)
    a = rng.normal(size=(11, 11))
    ukf.xa[:] = rng.normal(size=11)
    ukf.Pa[:] = a @ a.T + np.eye(11)
    x11, p11 = ukf.xa.copy(), ukf.Pa.copy()
    ukf.use_sensors(parse_sensor_set("gyro1,s2"))
    assert ukf.names == ("force_1", "force_2", "payload_kg", "bias_gyro1")
    keep = [0, 1, 2, 3, 4, 5, 6, 7]  # bias_gyro2 and the wear (indices 8 to 10) go
    np.testing.assert_array_equal(ukf.xa, x11[keep])
    np.testing.assert_array_equal(ukf.Pa, p11[np.ix_(keep, keep)])
    ukf.use_sensors(parse_sensor_set("all"))
    np.testing.assert_array_equal(ukf.xa[:8], x11[keep])
    np.testing.assert_array_equal(ukf.Pa[:8, :8], p11[np.ix_(keep, keep)])
    assert not ukf.xa[8:].any() and not ukf.Pa[8:, :8].any()
    # their priors, in mrad/s and as the wear itself
    np.testing.assert_allclose(np.diag(ukf.Pa)[8:], [3.5**2, 2.0**2, 2.0**2])
    np.linalg.cholesky(ukf.Pa)


def test_use_sensors_resizes_and_keeps_the_crane_estimate():
    ukf = Ukf(load_params(), load_tuning())
    assert ukf.names == () and ukf.xa.shape == (4,)
    ukf.reset(np.array([0.2, 0.01, -1.5, 0.0]), np.diag([1e-4, 1e-5, 1e-4, 1e-5]))
    ukf.use_sensors(parse_sensor_set("gyro1,s2"))
    assert ukf.names == ("force_1", "force_2", "payload_kg", "bias_gyro1")
    assert ukf.xa.shape == (8,) and ukf.Pa.shape == (8, 8)
    np.testing.assert_array_equal(ukf.xa[:4], [0.2, 0.01, -1.5, 0.0])
    # the prior, and the payload's consider term (observers.augment) in its sigma
    c = A.payload_consider_variance(ukf.p, load_tuning().torque_error[1])
    assert ukf.augmented()["payload_kg"] == (0.0, pytest.approx(math.sqrt(200.0 ** 2 + c)))
    off = Ukf(load_params(), dataclasses.replace(load_tuning(), augment="off"))
    off.use_sensors(parse_sensor_set("all"))
    assert off.names == ()


def _augmented_fx_hx(p, method, names, centre):
    """f and h of the augmented model for filterpy: the unknowns (in the kernel's units,
    ukf_work.AUG_UNIT) constant over a step, the payload's inertia at the estimate's
    (centre[0] kg, as the kernel's sigma points share it)."""
    idx = {n: W.N + i for i, n in enumerate(names)}

    def get(s, n):
        return s[idx[n]] * W.AUG_UNIT[A.NAMES.index(n)] if n in idx else 0.0

    def worn_friction(wear, th, om, length):
        """The friction a cylinder's wear adds at the step's start: its nominal Coulomb and
        viscous friction at rod speed v times wear (1 - exp(-(v / vs)^2)), held as a force."""
        v = length(math.cos(th), math.sin(th), p)[1] * om
        f = p[L.FC] * math.tanh(4.0 * v / p[L.VS]) + p[L.SIGMA2] * v
        return wear * f * (1.0 - math.exp(-(v / p[L.VS]) ** 2))

    def fx(s, dt, u):
        d1 = get(s, "force_1") - worn_friction(get(s, "wear_1"), s[0], s[1], lift_length_cs)
        d2 = get(s, "force_2") - worn_friction(get(s, "wear_2"), s[2], s[3], tilt_length_cs)
        r = m.step_scalar(*s[:4], *u, dt, p, method, d1, d2, get(s, "payload_kg"), centre[0])
        return np.concatenate([r, s[4:]])

    def hx_for(mask):
        def hx(s):
            z = np.empty(4)
            m.measure(s[:4], p, z)
            z[2] += get(s, "bias_gyro1")
            z[3] += get(s, "bias_gyro2")
            return z[mask]
        return hx
    return fx, hx_for


@pytest.mark.parametrize("method", [m.RK4, m.HEUN])
def test_augmented_ukf_equals_filterpy(method):
    """The augmented kernel (all seven unknowns) equals filterpy's UKF on the same augmented
    model, to rounding, over 600 steps with random sensor masks (the crane moving, so that
    the wear acts)."""
    p = load_params().vector()
    names = A.NAMES
    n = 4 + len(names)
    rng = np.random.default_rng(3 + method)
    dt, alpha = 1e-3, 0.5
    # in the kernel's units: kN, kN, 100 kg, mrad/s, mrad/s, 1, 1
    x0 = np.array([0.26, 0.01, -1.75, -0.02, 0.15, -0.08, 1.2, 1.0, -2.0, 1.5, 0.3])
    P0 = np.diag([1e-4, 1e-4, 1e-4, 1e-4, 0.3**2, 0.3**2, 0.2**2, 1.0, 1.0, 0.5, 0.5])
    Q = np.diag([1e-9, 1e-4, 1e-9, 1e-3, 1e-3, 1e-3, 0.1, 1e-4, 1e-4, 1e-4, 1e-4])
    R = np.diag([1e-4, 1e-4, 2e-3, 2e-3]) ** 2
    centre = [x0[6]]
    fx, hx_for = _augmented_fx_hx(p, method, names, centre)
    fp = UnscentedKalmanFilter(n, 4, dt, hx_for(np.ones(4, bool)), fx,
                               MerweScaledSigmaPoints(n, alpha, 2.0, 0.0))
    fp.x, fp.P, fp.Q = x0.copy(), P0.copy(), Q * dt
    tun = load_tuning()
    w = dataclasses.replace(tun, alpha=alpha, beta=2.0, kappa=0.0).weights(n)
    x, P = x0.copy(), P0.copy()
    sig, mats, vecs = (np.zeros((3, W.NSIG, W.NMAX)), np.zeros((6, W.NMAX, W.NMAX)),
                       np.zeros((W.NV, W.NMAX)))
    innov = np.zeros((1, 4))
    bounds = np.array([-0.42, 1.59, -2.96, -0.024, 1.0] + [-0.42, 1.59, -2.96, -0.024] * 2)
    aug = A.index_map(names)
    truth = x0[:4].copy()
    worst = 0.0
    for _ in range(600):
        u = np.array([48e5, 30e5, 30e5, 47e5]) + rng.normal(0, 2e5, 4)
        truth = np.array(m.step_scalar(*truth, *u, dt, p, method, 0.0, 0.0, 100.0, 100.0))
        z = np.empty(4)
        m.measure(truth, p, z)
        z += rng.normal(0, np.sqrt(np.diag(R)))
        mask = rng.random(4) < 0.7
        centre[0] = fp.x[6] * W.AUG_UNIT[W.A_MP]
        flags, _ = K.ukf_step(m.CRANE, x, P, u, z, mask, dt, p, Q, R, w, bounds, method, aug,
                              sig, mats, vecs, innov, 0)
        assert flags & K.FLAG_DIVERGED == 0
        fp.predict(u=u)
        if mask.any():
            fp.update(z[mask], R=R[np.ix_(mask, mask)], hx=hx_for(mask))
        scale = np.sqrt(np.diag(fp.P))
        worst = max(worst, np.abs((x - fp.x) / scale).max(),
                    np.abs((P - fp.P) / np.outer(scale, scale)).max())
    assert worst < 1e-7


def test_flag_bits_agree():
    """Both filters' kernels raise the mismatch with the bit the protocol names."""
    from observers.kernels import pf_run

    assert K.FLAG_MISMATCH == pf_run.FLAG_MISMATCH == FLAG_MISMATCH


@pytest.fixture(scope="module")
def payload_step_run():
    """A twin run with a 250 kg log gripped at 4 s, estimated with all four sensors."""
    st = TwinSettings(seed=11, duration_s=12.0, payload_schedule=((4.0, 250.0),))
    sensors, truth = simulate(st)
    ukf = Ukf(load_params(), load_tuning())
    run = estimate(ukf, sensors, parse_sensor_set("all"))
    t = (truth["t_ns"] - truth["t_ns"][0]) * 1e-9
    return run, truth, t, payload_at(0.0, st.payload_schedule, t)


def test_payload_converges_within_3_s_of_a_step(payload_step_run):
    run, _, t, true_kg = payload_step_run
    kg, sigma = run.unknown("payload_kg")
    # 3 s after the start (from its 200 kg prior) and after the step
    settled = (t >= 7.0) | ((t >= 3.0) & (t < 4.0))
    assert np.abs(kg - true_kg)[settled].max() <= 10.0
    # and its sigma says so: the error inside 3 sigma once settled
    assert np.mean(np.abs(kg - true_kg)[settled] <= 3 * sigma[settled]) > 0.95


def test_nees_covers_the_errors_on_cranes_it_was_not_tuned_on(payload_step_run):
    """Monte Carlo: all four sensors on the payload step and on a worn, perturbed crane; the
    share of steps whose NEES lies in the 95% chi-square band is about 0.95."""
    runs = [payload_step_run[:2]]
    st = TwinSettings(seed=12, duration_s=12.0, friction_scale=(3.0, 1.0), perturbation=1.0)
    sensors, truth = simulate(st)
    runs.append((estimate(Ukf(load_params(), load_tuning()), sensors,
                          parse_sensor_set("all")), truth))
    for run, truth in runs:
        x_true = np.column_stack([truth[s] for s in ("theta1", "omega1", "theta2", "omega2")])
        share = coverage(nees(run.x, run.P, x_true)[1000:], 4)
        assert 0.85 <= share <= 0.99, share


def test_with_both_angles_measured_the_rates_sigma_is_near_their_errors():
    """Monte Carlo with s1,s2 (no gyro): a log gripped, a worn perturbed crane, a perturbed
    one. Every run's NEES lies in the band on 0.90 to 0.99 of its steps, and the jib's rate's
    sigma is not far above its errors: the median of its squared normalised error (0.455
    for an honest sigma) was 0.14 to 0.20 on these runs with the one-angle rate noise, which
    made their sigma twice their errors (`q_*_angles_measured` in the tuning)."""
    omega2_z2 = []
    for st in (TwinSettings(seed=11, duration_s=12.0, payload_schedule=((6.0, 250.0),)),
               TwinSettings(seed=12, duration_s=12.0, friction_scale=(3.0, 1.0),
                            perturbation=1.0),
               TwinSettings(seed=14, duration_s=12.0, perturbation=1.0)):
        sensors, truth = simulate(st)
        run = estimate(Ukf(load_params(), load_tuning()), sensors, parse_sensor_set("s1,s2"))
        x_true = np.column_stack([truth[s] for s in ("theta1", "omega1", "theta2", "omega2")])
        share = coverage(nees(run.x, run.P, x_true)[1000:], 4)
        assert 0.90 <= share <= 0.99, (st.seed, share)
        omega2_z2.append(((run.x[:, 3] - x_true[:, 3]) ** 2 / run.P[:, 3, 3])[1000:])
    assert np.median(np.concatenate(omega2_z2)) > 0.22


def test_mismatch_is_raised_and_widens_the_sigma_where_the_model_is_wrong():
    """A 400 kg log the plain filter cannot explain raises the flag and widens its sigma; the
    augmented filter, which can, stays quiet."""
    st = TwinSettings(seed=13, duration_s=8.0, payload_kg=400.0)
    sensors, _ = simulate(st)
    mask = parse_sensor_set("gyro1,s2")
    plain = dataclasses.replace(load_tuning(), augment="off", torque_error=(0.0, 0.0))
    blind = dataclasses.replace(plain, consistency=(0.5, 1e9, 1e8, 1.0))
    flagged = estimate(Ukf(load_params(), plain), sensors, mask)
    unflagged = estimate(Ukf(load_params(), blind), sensors, mask)
    assert np.mean(flagged.flags & FLAG_MISMATCH > 0) > 0.5
    assert not (unflagged.flags & FLAG_MISMATCH).any()
    assert np.median(flagged.sigma[:, 0]) > 3 * np.median(unflagged.sigma[:, 0])
    quiet = estimate(Ukf(load_params(), load_tuning()), sensors, parse_sensor_set("all"))
    assert np.mean(quiet.flags[1000:] & FLAG_MISMATCH > 0) < 0.05


@pytest.mark.parametrize("sensor_set, expect", [
    ("all", ("force_1", "force_2", "payload_kg", "bias_gyro1", "bias_gyro2")),
    ("s1,s2", ("force_1", "force_2", "payload_kg")),
    ("gyro1,s2", ("payload_kg", "bias_gyro1")),
    ("s1,gyro2", ("payload_kg", "bias_gyro2")),
    ("gyro1,gyro2", ("payload_kg", "bias_gyro1", "bias_gyro2")),
    ("s2,gyro1,gyro2", ("payload_kg", "bias_gyro1", "bias_gyro2")),
])
def test_the_particle_filter_samples_the_forces_only_with_both_angles_measured(sensor_set,
                                                                                  expect):
    mask = parse_sensor_set(sensor_set)
    assert A.choose_sampled(mask) == expect
    assert set(expect) <= set(A.choose(mask))


def _update_case(seed: int, n: int, m: int):
    """A random update of n states from m channels, as the kernels hold it: (x0, P0, Pxz,
    S, K, y, mats, vecs), K the optimal gain Pxz S^-1."""
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(n, n))
    P0 = a @ a.T + n * np.eye(n)
    H = rng.normal(size=(m, n))
    Pxz, S = P0 @ H.T, H @ P0 @ H.T + np.eye(m)
    Kg, y = Pxz @ np.linalg.inv(S), rng.normal(size=m)
    mats, vecs = np.zeros((6, W.NMAX, W.NMAX)), np.zeros((W.NV, W.NMAX))
    mats[W.MK, :n, :m], mats[W.MPXZ, :n, :m], vecs[W.VY, :m] = Kg, Pxz, y
    return rng.normal(size=n), P0, Pxz, S, Kg, y, mats, vecs


def _schmidt(P0, Pxz, S, Kg, held):
    """The gain with the held states' rows zero, and the Joseph form of P after it."""
    Ks = Kg.copy()
    Ks[held] = 0.0
    return Ks, P0 - Ks @ Pxz.T - Pxz @ Ks.T + Ks @ S @ Ks.T


def test_against_an_end_stop_the_unknowns_are_held_schmidts_update():
    """Known answer of correct(): with the unknowns held (nk = 4 of 8), the crane's states
    take the plain update, the unknowns' estimates and own covariance stay, their covariance
    with the crane's states becomes P - Pxz K^T, and P stays symmetric positive definite;
    with nk = n it is the plain update."""
    n, m = 8, 2
    x0, P0, Pxz, S, Kg, y, mats, vecs = _update_case(5, n, m)
    x, P = x0.copy(), P0.copy()
    W.correct(x, P, mats, vecs, n, m, n)
    np.testing.assert_allclose(x, x0 + Kg @ y, rtol=1e-12)
    np.testing.assert_allclose(P, P0 - Kg @ S @ Kg.T, rtol=1e-10, atol=1e-12)
    x, P = x0.copy(), P0.copy()
    W.correct(x, P, mats, vecs, n, m, 4)
    Ks, joseph = _schmidt(P0, Pxz, S, Kg, slice(4, None))
    np.testing.assert_allclose(x, x0 + Ks @ y, rtol=1e-12)
    np.testing.assert_allclose(P, joseph, rtol=1e-10, atol=1e-12)
    assert (P[4:, 4:] == P0[4:, 4:]).all() and (P == P.T).all()
    assert np.linalg.eigvalsh(P).min() > 0.0


def test_at_a_payload_step_the_forces_and_wears_are_held_schmidts_update():
    """Known answer of correct_holding(): all seven unknowns estimated (11 states), the
    lumped forces and the wears held, the crane's states, the payload and the gyro biases
    corrected; the Joseph form of the gain with the held rows zero, P symmetric positive
    definite, the held states' estimates and own covariance unchanged."""
    n, m = 11, 4
    aug = np.arange(W.NA, dtype=np.int64) + W.N  # force 1, 2, payload, biases, wears
    held = [aug[W.A_F1], aug[W.A_F2], aug[W.A_W1], aug[W.A_W2]]
    x0, P0, Pxz, S, Kg, y, mats, vecs = _update_case(7, n, m)
    x, P = x0.copy(), P0.copy()
    W.correct_holding(x, P, mats, vecs, n, m, aug)
    Ks, joseph = _schmidt(P0, Pxz, S, Kg, held)
    np.testing.assert_allclose(x, x0 + Ks @ y, rtol=1e-12)
    np.testing.assert_allclose(P, joseph, rtol=1e-10, atol=1e-12)
    assert (x[held] == x0[held]).all() and (P[np.ix_(held, held)] == P0[np.ix_(held, held)]).all()
    assert (P == P.T).all() and np.linalg.eigvalsh(P).min() > 0.0
    # without the wears (where they are not estimated) only the forces are held
    aug[W.A_W1] = aug[W.A_W2] = -1
    x, P = x0[:9].copy(), P0[:9, :9].copy()
    W.correct_holding(x, P, mats, vecs, 9, m, aug)
    Ks, joseph = _schmidt(P0[:9, :9], Pxz[:9], S, Kg[:9], held[:2])
    np.testing.assert_allclose(x, x0[:9] + Ks @ y, rtol=1e-12)
    np.testing.assert_allclose(P, joseph, rtol=1e-10, atol=1e-12)


def test_a_boom_driven_into_its_end_stop_keeps_its_payload_and_forces():
    """A 400 kg log held from the start (seed 1003): at 24.3 s the cycle lowers the boom
    into the lift cylinder's retracted end, where the twin's boom rests against its stop and
    chatters, held by a force the observer's model does not have (the stop's). With the
    unknowns learned there the payload went to 482 kg (608 just after), the lift
    cylinder's lumped force to 6.7 kN; held while against a stop, they stay."""
    sensors, truth = simulate(TwinSettings(seed=1003, payload_kg=400.0, duration_s=30.0))
    assert truth["theta1"].min() < -0.43  # into the stop (-0.4254 rad)
    ukf = Ukf(load_params(), load_tuning())
    run = estimate(ukf, sensors, parse_sensor_set("all"))
    payload, force1 = run.unknown("payload_kg")[0], run.unknown("force_1")[0]
    stop = slice(24_300, 27_500)  # against the stop: held
    assert np.ptp(payload[stop]) < 1.0 and np.ptp(force1[stop]) < 10.0
    # off it again (the twin's stop gives way 80 mrad under this load, which the estimate
    # follows within the stroke's slack: test_end_stops): within 10 kg 1 s after
    after = slice(28_500, None)
    assert np.abs(payload[after] - 400.0).max() < 10.0, np.abs(payload[after] - 400.0).max()
    assert np.abs(force1[24_000:]).max() < 1000.0


def test_the_payloads_sigma_holds_its_consider_term():
    """The payload's reported variance adds the jib's torque budget as a mass at the tip's
    reach: (200 N m / (g 2.126 m))^2, 9.59 kg squared."""
    p = load_params().vector()
    assert math.sqrt(A.payload_consider_variance(p, 200.0)) == pytest.approx(9.59, abs=0.01)
    assert A.payload_consider_variance(p, 0.0) == 0.0


def test_a_jib_heavier_than_the_model_reads_as_payload_and_the_sigma_says_so():
    """The plant's jib 10 % heavier than the observer's (one sigma of its stated
    uncertainty), no payload: to the data a torque error of the jib is a mass at the tip, and
    the payload reads some 10 kg. Its sigma covers that (the consider term, 9.6 kg) where
    the filter's own (about 4 kg) did not: the error within 1.96 sigma on more than the 95 %
    of the steps after the first 3 s an honest sigma gives (0.964: while the jib first moves
    one way, 3 to 8 s, the tilt's wear takes up part of its torque, -0.6, and the payload
    reads up to 22 kg, and its slower walk where both angles are measured holds that longer;
    0.984 with the quicker walk, and with the wear held at zero every step was covered; a
    crane tared at commissioning reads none of it: tests/appliance/test_tare.py), in the whole run's
    report and in the live call's alike. (At 20 %, two sigmas, it read 17 to 22 kg, 1.7 to 1.9
    sigma, before the wear was estimated.)"""
    params = load_params()
    plant = params.with_values(bodies__jib_mass=1.1 * params["bodies.jib_mass"])
    sensors, _ = simulate(TwinSettings(seed=31, duration_s=12.0), plant)
    ukf = Ukf(params, load_tuning())
    run = estimate(ukf, sensors, parse_sensor_set("all"))
    kg, sigma = run.unknown("payload_kg")
    late = slice(3000, None)
    assert np.median(np.abs(kg[late])) > 5.0  # read as a payload
    assert np.mean(np.abs(kg[late]) <= 1.959964 * sigma[late]) > 0.95
    assert sigma.min() >= math.sqrt(A.payload_consider_variance(ukf.p, 200.0))
    out = np.zeros(2)
    ukf.payload_into(out)  # the live call's report: the whole run's last step, to the bit
    assert out[1] == run.augmented[-1, 1, A.NAMES.index("payload_kg")]
    assert ukf.augmented()["payload_kg"][1] == pytest.approx(sigma[-1], rel=1e-15)
