"""The consider term of an unmeasured angle: the sigma reported for theta1 (theta2) where no
cylinder sensor measures it adds the model's torque error over the torque balance's slope,
and changes nothing the filter estimates."""

import dataclasses

import numpy as np
import pytest

from appliance.core.channels import parse_sensor_set
from drivers.twin.source import TwinSettings, simulate
from observers.estimate import estimate, prepare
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
    covariance are bit for bit those of a filter without it."""
    sensors, _ = twin_4s
    a_ukf, a = _run(sensors, "gyro1,s2", TORQUE, augment="auto")
    b_ukf, b = _run(sensors, "gyro1,s2", (0.0, 0.0), augment="auto")
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.augmented, b.augmented)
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
