"""The first estimate: a crane that starts holding a log, with its jib's angle measured and its
boom's not. Both joints' balances give the boom's angle and the payload (known answers on the
twin, whose first sample is at rest), and the UKF then holds the boom's angle where a start
from an empty hook would leave it 1 rad off."""

import math

import numpy as np
import pytest

from appliance.core.channels import parse_sensor_set
from drivers.twin.source import TwinSettings, simulate
from observers.estimate import estimate, prepare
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


def test_no_balance_in_range_says_so():
    u, true = first_sample(0.0)
    u = np.array([3e8, 0.0, 3e8, 0.0])  # 3 kbar: no payload in range holds the booms down
    assert all(math.isnan(v) for v in joint_balance(float(true["theta2"]), u,
                                                      load_params().vector()))


@pytest.mark.parametrize("sensor_set", ["gyro1,s2", "s2,gyro1,gyro2"])
def test_a_crane_started_under_load_is_estimated_from_its_first_second(sensor_set):
    """250 kg held from the start, with the twin's sensor biases and noise: the boom's angle
    within 0.05 rad after 1 s and the payload within 30 kg after 3 s, both inside their
    3 sigma."""
    sensors, truth = simulate(TwinSettings(seed=21, duration_s=6.0, payload_kg=250.0))
    ukf = Ukf(load_params(), load_tuning())
    run = estimate(ukf, sensors, parse_sensor_set(sensor_set))
    err = run.x[:, 0] - truth["theta1"]
    sigma = np.sqrt(run.P[:, 0, 0])
    assert np.abs(err[1000:]).max() < 0.05
    assert np.mean(np.abs(err[1000:]) <= 3 * sigma[1000:]) > 0.95
    kg, kg_sigma = run.unknown("payload_kg")
    assert np.abs(kg[3000:] - 250.0).max() < 30.0
    assert np.all(np.abs(kg[3000:] - 250.0) <= 3 * kg_sigma[3000:])
