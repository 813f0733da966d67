"""The consider term of an unmeasured angle: the sigma reported for theta1 (theta2) where no
cylinder sensor measures it adds the model's torque error over the torque balance's slope,
and changes nothing the filter estimates; with neither angle measured the rates add what is
left unresolved of the gyro biases."""

import dataclasses

import numpy as np
import pytest

from appliance.core.channels import parse_sensor_set
from drivers.twin.source import TwinSettings, simulate
from observers.augment import NAMES, payload_consider_variance
from observers.estimate import estimate, prepare
from observers.kernels import mismatch as M
from observers.kernels import ukf_consistency as C
from observers.kernels.mismatch import MC_FLOOR1, MC_FLOOR2
from observers.model.dynamics import static_residual
from observers.model.params import load_params
from observers.tuning import load_tuning
from observers.ukf import Ukf

TORQUE = (150.0, 200.0)


@pytest.fixture(scope="module")
def twin_4s():
    return simulate(TwinSettings(seed=5, duration_s=4.0))


def _run(sensors, sensor_set, torque, augment="off"):
    tun = dataclasses.replace(load_tuning(), augment=augment, torque_error=torque)
    ukf = Ukf(load_params(), tun)
    return ukf, estimate(ukf, sensors, parse_sensor_set(sensor_set))


def _slope(fn, x0, h=1e-6):
    return (fn(x0 + h) - fn(x0 - h)) / (2 * h)


@pytest.mark.parametrize("sensor_set,joints", [("gyro1,s2", (0,)), ("gyro1,gyro2", (0, 2)),
                                               ("all", ())])
def test_reported_variance_adds_torque_error_over_the_balance_slope(twin_4s, sensor_set,
                                                                    joints):
    """Known answer: the static torque balance (dynamics.static_residual, at the angles
    themselves where the kernel turns cos and sin) by a numpy central difference at the final
    estimate, without augmented unknowns."""
    sensors, _ = twin_4s
    ukf, run = _run(sensors, sensor_set, TORQUE)
    u = prepare(sensors, parse_sensor_set(sensor_set))[0][-1]
    p = ukf.p
    th1, th2 = ukf.xa[0], ukf.xa[2]
    own = ukf.Pa[:4, :4]
    expect = own.copy()
    if 0 in joints:
        d = _slope(lambda t: static_residual(t, th2, u, p)[0], th1)
        expect[0, 0] += (TORQUE[0] / abs(d)) ** 2
    if 2 in joints:
        d = _slope(lambda t: static_residual(th1, t, u, p)[1], th2)
        expect[2, 2] += (TORQUE[1] / abs(d)) ** 2
    # with neither angle measured, never below the spread of the poses the pressures allow
    floor = ukf.mcfg[[MC_FLOOR1, MC_FLOOR2]]
    assert (floor > 0).all() == (joints == (0, 2))
    expect[0, 0], expect[2, 2] = max(expect[0, 0], floor[0]), max(expect[2, 2], floor[1])
    np.testing.assert_allclose(run.P[-1], expect, rtol=1e-5, atol=0)
    np.testing.assert_array_equal(run.P[-1], ukf.P)
    if joints:  # and it is not small beside what the filter claims on its own
        assert run.P[-1, joints[0], joints[0]] > 2 * own[joints[0], joints[0]]


def test_consider_term_changes_no_estimate(twin_4s):
    """The term is only reported: the estimates, augmented unknowns and the filter's own
    covariance are bit for bit those of a filter without it (whose payload's reported
    variance lacks the payload's consider term, from the same torque budget)."""
    sensors, _ = twin_4s
    a_ukf, a = _run(sensors, "gyro1,s2", TORQUE, augment="auto")
    b_ukf, b = _run(sensors, "gyro1,s2", (0.0, 0.0), augment="auto")
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.augmented[:, 0], b.augmented[:, 0])
    j = NAMES.index("payload_kg")
    others = [i for i in range(len(NAMES)) if i != j]
    np.testing.assert_array_equal(a.augmented[:, 1, others], b.augmented[:, 1, others])
    np.testing.assert_allclose(a.augmented[:, 1, j] - b.augmented[:, 1, j],
                               payload_consider_variance(a_ukf.p, TORQUE[1]), rtol=1e-9)
    np.testing.assert_array_equal(a_ukf.Pa, b_ukf.Pa)
    assert (a.P[:, 0, 0] > b.P[:, 0, 0]).all()
    np.testing.assert_array_equal(a.P[:, 1:, 1:], b.P[:, 1:, 1:])


def test_per_sample_call_reports_the_same_as_a_whole_run(twin_4s):
    """The live path (one sample a call) reports the covariance the whole run does."""
    sensors, _ = twin_4s
    mask = parse_sensor_set("gyro1,s2")
    ukf, run = _run(sensors[:500], "gyro1,s2", TORQUE, augment="auto")
    live = Ukf(load_params(), ukf.tuning)
    u_hold, u_now, z, present, dt = prepare(sensors[:500], mask)
    live.use_sensors(mask)
    live.start(z[0], present[0], u_now[0])
    for k in range(500):
        live.step(u_hold[k], z[k], present[k], dt[k])
    np.testing.assert_array_equal(live.P, run.P[-1])
    np.testing.assert_array_equal(live.x, run.x[-1])


def test_an_unresolved_bias_adds_what_the_drift_leaves_where_neither_angle_is_measured():
    """Known answer (kernels.ukf_consistency.report_unresolved_biases): with the angles'
    floor set, a gyro bias's reported variance is raised to 1 / (1 / prior^2 + T^2 / (2 v)),
    v the mean over T seconds of its angle's reported variance (gyro 2's: theta1 + theta2),
    where the filter's own is less, and the rates take the same raise (omega1 = gyro1 - b1,
    omega2 = gyro2 - b2 - omega1); with an angle measured (no floor) nothing is added."""
    prior, dt, steps = 3.5e-3, 1e-3, 20_000
    aug = np.array([-1, -1, -1, 4, 5])  # the two biases after the crane's states
    P = np.eye(6) * 1e-4
    P[4, 4] = P[5, 5] = (0.5e-3 / 1e-3) ** 2  # 0.5 mrad/s in the kernel's unit (mrad/s)
    mcfg = np.zeros(M.MC_SIZE)
    mcfg[MC_FLOOR1] = mcfg[MC_FLOOR2] = 0.09
    mcfg[M.MC_BIAS_SD] = prior
    mon, rep = np.zeros(C.MON_SIZE), np.zeros((4, 4))
    for i in range(steps):
        rep[:] = 0.0
        v1 = 0.05 + 0.1 * i / (steps - 1)  # mean 0.1 rad^2
        C.report_unresolved_biases(mon, P, aug, mcfg, v1, 0.2, dt, rep)
    t = steps * dt
    u1 = 1.0 / (1.0 / prior ** 2 + t * t / (2 * 0.1))
    u2 = 1.0 / (1.0 / prior ** 2 + t * t / (2 * 0.3))
    l1, l2 = u1 - 0.5e-3 ** 2, u2 - 0.5e-3 ** 2
    np.testing.assert_allclose(mon[C.MON_LIFT:C.MON_LIFT + 2], (l1, l2), rtol=1e-3)
    expect = np.zeros((4, 4))
    expect[1, 1], expect[3, 3], expect[1, 3], expect[3, 1] = l1, l2 + l1, -l1, -l1
    np.testing.assert_allclose(rep, expect, rtol=1e-3)
    assert np.all(np.linalg.eigvalsh(rep) >= -1e-18)  # a covariance it adds
    mcfg[MC_FLOOR1] = mcfg[MC_FLOOR2] = 0.0  # an angle measured
    rep[:] = 0.0
    C.report_unresolved_biases(mon, P, aug, mcfg, 0.0, 0.2, dt, rep)
    assert not rep.any() and not mon[C.MON_LIFT:C.MON_LIFT + 2].any()


@pytest.mark.parametrize("seed,before", [(101, 4.09), (102, 1.54)])
def test_with_the_gyros_alone_the_rates_sigma_says_how_little_is_known_of_the_bias(seed,
                                                                                    before):
    """With neither angle measured the UKF learns its gyro biases against a pose only the
    pressures tell (0.3 rad): its own bias sigma fell to 0.8 mrad/s, and the rate's misses
    were up to four of its sigmas (RMS over the last 10 s of 20: 4.09 and 1.54 on these
    cranes). With the unresolved bias reported the rate's z is near 1 or below, the bias's
    sigma near its prior, and the live call reports what the whole run does."""
    sensors, truth = simulate(TwinSettings(seed=seed, duration_s=20.0))
    mask = parse_sensor_set("gyro1,gyro2")
    late = slice(10_000, None)
    z, runs = {}, {}
    for on in (True, False):
        ukf = Ukf(load_params(), load_tuning())
        if not on:
            ukf.mcfg[M.MC_BIAS_SD] = 0.0
        runs[on] = run = estimate(ukf, sensors, mask)
        e = run.x[late, 1] - truth["omega1"][late]
        z[on] = np.sqrt(np.mean(e ** 2 / run.P[late, 1, 1]))
        assert np.all(np.linalg.eigvalsh(run.P[late]) > 0)
    assert z[False] == pytest.approx(before, abs=0.01)
    assert z[True] < 0.4 * z[False] and z[True] < 1.6, z
    np.testing.assert_array_equal(runs[True].x, runs[False].x)  # only reported
    _, sd = runs[True].unknown("bias_gyro1")
    prior = load_tuning().aug_prior(("bias_gyro1",))[0]
    assert 0.9 * prior < sd[-1] <= prior
    live = Ukf(load_params(), load_tuning())
    u_hold, u_now, zs, present, dt = prepare(sensors[:3000], mask)
    live.use_sensors(mask)
    live.start(zs[0], present[0], u_now[0])
    for k in range(3000):
        live.step(u_hold[k], zs[k], present[k], dt[k])
    np.testing.assert_array_equal(live.P, runs[True].P[2999])
    assert live.augmented()["bias_gyro1"][1] == runs[True].unknown("bias_gyro1")[1][2999]
    # an angle sensor switched on: the bias is learnt, and its sigma is the filter's own again
    live.use_sensors(parse_sensor_set("all"))
    _, _, zs, present, _ = prepare(sensors[3000:3010], parse_sensor_set("all"))
    for k in range(10):
        live.step(u_hold[2999], zs[k], present[k], dt[2999])
    j = live.names.index("bias_gyro1")
    assert live.augmented()["bias_gyro1"][1] == np.sqrt(live.Pa[4 + j, 4 + j]) * 1e-3
