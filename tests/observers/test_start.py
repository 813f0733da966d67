"""The first estimate: a crane that starts holding a log, with its jib's angle measured and its
boom's not. Both joints' balances give the boom's angle and the payload (known answers on the
twin, whose first sample is at rest), and the UKF then holds the boom's angle where a start
from an empty hook would leave it 1 rad off. With the gyros alone, the start's sigma is the
spread of the poses the pressures allow (checked against a brute-force sum), and it covers
the true pose."""

import math

import numpy as np
import pytest

from appliance.core.channels import parse_sensor_set
from drivers.twin.source import TwinSettings, simulate
from observers.estimate import estimate, prepare
from observers.kernels.mismatch import MC_FLOOR1, MC_FLOOR2
from observers.model.params import load_params
from observers.start import joint_balance
from observers.tuning import load_tuning
from observers.ukf import Ukf


def first_sample(kg: float, seed: int = 5):
    st = TwinSettings(seed=seed, duration_s=0.01, payload_kg=kg, bias_scale=0.0,
                      noise_scale=0.0)
    sensors, truth = simulate(st)
    u = prepare(sensors, parse_sensor_set("all"))[0][0]
    return u, truth[0]


@pytest.mark.parametrize("kg", [0.0, 120.0, 250.0, 400.0])
def test_both_balances_give_the_boom_angle_and_the_payload(kg):
    """Exact sensors: the twin's own angle and payload (the model's parameters are the
    twin's, so only the twin's friction at rest stands between them)."""
    u, true = first_sample(kg)
    theta1, found, slope = joint_balance(float(true["theta2"]), u, load_params().vector())
    assert theta1 == pytest.approx(true["theta1"], abs=0.02)
    assert found == pytest.approx(kg, abs=15.0)
    assert slope != 0.0 and math.isfinite(slope)


@pytest.mark.parametrize("kg", [120.0, 250.0, 400.0])
def test_with_the_boom_angle_measured_both_balances_give_the_jib_angle(kg):
    """The other way round: the boom's angle known, the boom's balance gives the payload at
    every jib angle and the jib's balance picks the angle. (An empty hook leaves the jib's
    balance alone to say where the jib is, as before.)"""
    u, true = first_sample(kg)
    theta2, found, _ = joint_balance(float(true["theta1"]), u, load_params().vector(),
                                     measured=0)
    assert theta2 == pytest.approx(true["theta2"], abs=0.02)
    assert found == pytest.approx(kg, abs=15.0)


def test_no_balance_in_range_says_so():
    u, true = first_sample(0.0)
    u = np.array([3e8, 0.0, 3e8, 0.0])  # 3 kbar: no payload in range holds the booms down
    assert all(math.isnan(v) for v in joint_balance(float(true["theta2"]), u,
                                                      load_params().vector()))


@pytest.mark.parametrize("sensor_set", ["gyro1,s2", "s2,gyro1,gyro2", "s1,gyro1,gyro2"])
def test_a_crane_started_under_load_is_estimated_from_its_first_second(sensor_set):
    """250 kg held from the start, with the twin's sensor biases and noise: the unmeasured
    angle within 0.05 rad after 1 s and the payload within 30 kg after 3 s, both inside
    their 3 sigma."""
    sensors, truth = simulate(TwinSettings(seed=21, duration_s=6.0, payload_kg=250.0))
    ukf = Ukf(load_params(), load_tuning())
    run = estimate(ukf, sensors, parse_sensor_set(sensor_set))
    j = 2 if sensor_set.startswith("s1") else 0
    err = run.x[:, j] - truth["theta2" if j else "theta1"]
    sigma = np.sqrt(run.P[:, j, j])
    assert np.abs(err[1000:]).max() < 0.05
    assert np.mean(np.abs(err[1000:]) <= 3 * sigma[1000:]) > 0.95
    kg, kg_sigma = run.unknown("payload_kg")
    assert np.abs(kg[3000:] - 250.0).max() < 30.0
    assert np.all(np.abs(kg[3000:] - 250.0) <= 3 * kg_sigma[3000:])


def test_the_pose_posterior_matches_a_brute_force_sum():
    """kernels.consider.pose_posterior against the same posterior summed in numpy from the
    model's torque balances, on a coarse grid."""
    from observers.kernels.consider import pose_posterior
    from observers.model.dynamics import static_residual_cs
    from observers.model.geometry import lift_length, tilt_length

    u, _ = first_sample(120.0)
    p = load_params().vector()
    g1, g2, gm = np.linspace(-0.4, 1.5, 9), np.linspace(-2.9, -0.1, 11), np.linspace(0, 400, 5)
    t1, t2, fsd, msd = 150.0, 200.0, 1000.0, 200.0
    out = np.empty(8)
    pose_posterior(u, p, t1, t2, fsd, g1, g2, gm, msd, out)
    A, B, M = np.meshgrid(g1, g2, gm, indexing="ij")
    q = np.empty(A.shape)
    for idx in np.ndindex(A.shape):
        a, b, m = A[idx], B[idx], M[idx]
        r = static_residual_cs(math.cos(a), math.sin(a), math.cos(b), math.sin(b), u, p,
                               0.0, 0.0, m)
        w1 = t1 ** 2 + (lift_length(a, p)[1] * fsd) ** 2
        w2 = t2 ** 2 + (tilt_length(b, p)[1] * fsd) ** 2
        q[idx] = r[0] ** 2 / w1 + r[1] ** 2 / w2 + (m / msd) ** 2
    w = np.exp(-0.5 * (q - q.min()))
    w /= w.sum()
    m1, m2, mm = (w * A).sum(), (w * B).sum(), (w * M).sum()
    expect = [m1, m2, (w * (A - m1) ** 2).sum(), (w * (B - m2) ** 2).sum(),
              (w * (A - m1) * (B - m2)).sum(), mm, math.sqrt((w * (M - mm) ** 2).sum()),
              q.min()]
    np.testing.assert_allclose(out, expect, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("kg", [0.0, 250.0])
def test_with_the_gyros_alone_the_start_says_how_little_the_pressures_tell(kg):
    """Neither angle measured: the start's sigmas are those of the poses the pressures
    allow (tenths of a radian, not the prior's guess), and they cover the true pose; the
    UKF never reports an angle's variance below that spread."""
    sensors, truth = simulate(TwinSettings(seed=22, duration_s=3.0, payload_kg=kg))
    ukf = Ukf(load_params(), load_tuning())
    run = estimate(ukf, sensors, parse_sensor_set("gyro1,gyro2"))
    sd0 = np.sqrt(run.P[0, [0, 2], [0, 2]])
    err0 = np.abs(run.x[0, [0, 2]] - [truth["theta1"][0], truth["theta2"][0]])
    assert np.all(sd0 > 0.1) and np.all(err0 <= 2.5 * sd0)
    floor = ukf.mcfg[[MC_FLOOR1, MC_FLOOR2]]
    assert np.all(floor > 0.01)
    assert np.all(run.P[:, 0, 0] >= floor[0]) and np.all(run.P[:, 2, 2] >= floor[1])
    assert np.all(np.linalg.eigvalsh(run.P) > 0)  # still a covariance
    # an angle sensor switched on: the spread no longer holds
    ukf.use_sensors(parse_sensor_set("gyro1,s2"))
    assert np.all(ukf.mcfg[[MC_FLOOR1, MC_FLOOR2]] == 0.0)
