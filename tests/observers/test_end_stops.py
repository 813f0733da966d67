"""A crane on its end stop, past the stroke's nominal end: the stop gives under load (the
twin's, seed 1003 with a 400 kg log: the lowered boom's lift cylinder reads 17 mm past its
nominal retracted end from 24.4 to 27.5 s), and a real cylinder's reading passes the nominal
end by its mounting's play and its sensor's zero. Where the sensor set measures that
cylinder's position, the filters' end stops lie a slack past the nominal end
(start.STROKE_SLACK_M) and a joint on its stop is held there (dynamics.solve_held)."""

import numpy as np
import pytest

from appliance.core.channels import STATE_NAMES, parse_sensor_set
from drivers.twin.source import TwinSettings, simulate
from observers.estimate import estimate
from observers.kernels import pf as PK
from observers.model import dynamics as m
from observers.model import layout as L
from observers.model.geometry import lift_angle, tilt_angle
from observers.model.params import load_params
from observers.pf import ParticleFilter
from observers.protocol import FLAG_MISMATCH
from observers.start import STROKE_SLACK_M, THETA2_RANGE, joint_bounds
from observers.tuning import load_pf_tuning, load_tuning
from observers.ukf import Ukf


@pytest.fixture(scope="module")
def on_the_stop():
    """28 s of seed 1003 with a 400 kg log, and the steps whose s1 reads more than 5 mm past
    the lift cylinder's nominal retracted end."""
    sensors, truth = simulate(TwinSettings(seed=1003, payload_kg=400.0, duration_s=28.0))
    p = load_params().vector()
    past = sensors["s1"] < p[L.L1MIN] - 0.005
    assert 3000 < np.count_nonzero(past) and sensors["s1"].min() < p[L.L1MIN] - 0.015
    return sensors, np.column_stack([truth[k] for k in STATE_NAMES]), past


def test_the_slack_is_given_where_the_cylinder_is_measured():
    """Known answer: the end stops 25 mm of stroke past the nominal ends where s1 (the lift)
    and s2 (the tilt's retracted end) are measured, the nominal ends after them; without the
    reading the end stops are the nominal ends."""
    p, tuning = load_params().vector(), load_tuning()
    nominal = [lift_angle(p[L.L1MIN], p), lift_angle(p[L.L1MIN] + p[L.H1], p),
               THETA2_RANGE[0], tilt_angle(p[L.L2MIN], p)]
    b = joint_bounds(p, tuning, parse_sensor_set("s1,s2"))
    np.testing.assert_allclose(b[5:9], nominal, rtol=1e-8)
    s = STROKE_SLACK_M
    np.testing.assert_allclose(b[:4], [lift_angle(p[L.L1MIN] - s, p),
                                       lift_angle(p[L.L1MIN] + p[L.H1] + s, p), nominal[2],
                                       tilt_angle(p[L.L2MIN] - s, p)], rtol=1e-12)
    assert b[0] < nominal[0] - 0.1 and b[1] > nominal[1] and b[3] > nominal[3] + 0.05
    assert b[4] == tuning.max_rate
    gyros = joint_bounds(p, tuning, parse_sensor_set("gyro1,gyro2"))
    np.testing.assert_array_equal(gyros[:4], gyros[5:9])
    tilt_only = joint_bounds(p, tuning, parse_sensor_set("gyro1,s2"))
    assert tilt_only[0] == tilt_only[5] and tilt_only[3] == b[3]


def test_a_joint_on_its_stop_is_held_against_the_push_only():
    """Known answer of solve_held: on its stop (between the nominal end and the end stop) a
    joint pushed further gets no acceleration and the other joint moves on its own row of
    M qdd = r; pushed back, beyond the end stop (a sigma point drawn out there) or with no
    slack, the free solution."""
    m11, m12, m22, r1, r2 = 3000.0, 800.0, 500.0, -9000.0, 400.0
    free = m.solve_mass(m11, m12, m22, r1, r2)
    assert free[0] < 0.0
    b = np.array([-0.55, 1.8, -2.97, 0.08, 1.0, -0.43, 1.6, -2.97, -0.02])
    mid = -1.0  # the jib far from its ends
    assert m.solve_held(m11, m12, m22, r1, r2, -0.5, mid, b) == (0.0, r2 / m22)
    assert m.solve_held(m11, m12, m22, r1, r2, -0.43, mid, b) == (0.0, r2 / m22)
    assert m.solve_held(m11, m12, m22, -r1, r2, -0.5, mid, b) == m.solve_mass(m11, m12, m22,
                                                                              -r1, r2)
    assert m.solve_held(m11, m12, m22, r1, r2, -0.6, mid, b) == free  # beyond the end stop
    assert m.solve_held(m11, m12, m22, r1, r2, 0.2, mid, b) == free  # off the stop
    no_slack = b.copy()
    no_slack[:4] = b[5:]
    assert m.solve_held(m11, m12, m22, r1, r2, -0.43, mid, no_slack) == free
    # both joints on their stops and pushed: neither moves; the jib alone: the boom's row
    up = m.solve_mass(m11, m12, m22, -r1, 9000.0)
    assert up[1] > 0.0
    assert m.solve_held(m11, m12, m22, -r1, 9000.0, 0.2, 0.0, b) == (-r1 / m11, 0.0)
    assert m.solve_held(m11, m12, m22, r1, 9000.0, -0.5, 0.0, b) == (0.0, 0.0)


@pytest.mark.parametrize("sensor_set, angle, rate", [("all", 1e-3, 0.01), ("s1,s2", 2e-3, 0.05)])
def test_the_ukf_follows_a_boom_past_its_nominal_stroke_end(on_the_stop, sensor_set, angle,
                                                            rate):
    """Before the slack the estimate stopped at the nominal end, 0.079 rad from the crane,
    with a sigma of 2 microrad (theta1's z 31,000 RMS) and the mismatch flag on every one of
    those steps; now theta1 within 0.1 mrad (all four sensors) or 1 mrad (s1,s2), and with
    all four sensors every state's z about 1 to 2 RMS and the flag never raised. The payload
    stays where it was (the unknowns are held on the stop)."""
    sensors, truth, past = on_the_stop
    run = estimate(Ukf(load_params(), load_tuning()), sensors, parse_sensor_set(sensor_set))
    err = (run.x - truth)[past]
    assert np.abs(err[:, [0, 2]]).max() < angle, np.abs(err).max(axis=0)
    assert np.abs(err[:, [1, 3]]).max() < rate, np.abs(err).max(axis=0)
    kg = run.unknown("payload_kg")[0][past]
    assert np.abs(kg - 400.0).max() < 5.0
    if sensor_set == "all":
        z = np.sqrt(np.mean((err / run.sigma[past]) ** 2, axis=0))
        assert np.all(z < 2.5), z
        assert not np.any(run.flags[past] & FLAG_MISMATCH)


def test_the_particle_filter_keeps_its_weights_past_the_nominal_stroke_end(on_the_stop):
    """Before the slack no particle could follow the reading: the weights collapsed on
    every one of those 3,184 steps (redrawn around the measurement, flagged) and theta1 was
    0.079 rad off; now none collapses, and the angles are within 0.2 mrad."""
    sensors, truth, past = on_the_stop
    pf = ParticleFilter(load_params(), load_pf_tuning(), particles=1024, seed=7,
                        backend="serial")
    run = estimate(pf, sensors, parse_sensor_set("all"))
    assert not np.any(run.flags[past] & PK.FLAG_RECOVERED)
    err = (run.x - truth)[past]
    assert np.abs(err[:, [0, 2]]).max() < 5e-4, np.abs(err).max(axis=0)
    assert np.abs(err[:, [1, 3]]).max() < 0.02, np.abs(err).max(axis=0)


@pytest.mark.parametrize("make", [
    lambda: Ukf(load_params(), load_tuning()),
    lambda: ParticleFilter(load_params(), load_pf_tuning(), particles=256, backend="serial"),
])
def test_switching_a_cylinder_sensor_moves_its_end_stops(make):
    """The TUI's and the control channel's sensor toggles reach the bounds: s1 switched off,
    the lift's end stops go back to the nominal ends; on again, the slack."""
    f = make()
    f.use_sensors(parse_sensor_set("all"))
    slack = f.bounds.copy()
    f.use_sensors(parse_sensor_set("s2,gyro1,gyro2"))
    assert f.bounds[0] == f.bounds[5] and f.bounds[1] == f.bounds[6]
    assert f.bounds[3] == slack[3] > f.bounds[8]  # the tilt's slack stays with s2
    f.use_sensors(parse_sensor_set("all"))
    np.testing.assert_array_equal(f.bounds, slack)


def test_without_s1_the_ukf_follows_a_boom_its_gyro_sees_past_the_end():
    """gyro1,s2, seed 7: a 400 kg log gripped at 5 s, the boom lowered onto its stop and 60
    mrad past the nominal end (24.5 to 27.5 s), the log let go at 25 s. Held at the nominal
    end, the estimate put gyro 1's reading of the boom going on into the other states: as
    the boom bounced out of the hold's reach the lift's lumped force took 45 kN and the
    payload -1,200 kg, then theta1 was 0.29 rad off with omega1's z at -17 for 10 s. On its
    stop with gyro 1 measured the estimate takes the slack (ukf_work.on_stop_bounds): the
    forces stay within 3 kN, the payload is the empty hook's from 29 s, theta1 within 0.1 rad
    and its sigma says so."""
    sched = ((5.0, 400.0), (25.0, 0.0))
    sensors, truth = simulate(TwinSettings(seed=7, duration_s=40.0, payload_schedule=sched))
    assert truth["theta1"].min() < -0.47  # the nominal end: -0.425 rad
    run = estimate(Ukf(load_params(), load_tuning()), sensors, parse_sensor_set("gyro1,s2"))
    for name in ("force_1", "force_2"):
        assert np.abs(run.unknown(name)[0]).max() < 3000.0, name
    after = slice(29_000, None)
    assert np.abs(run.unknown("payload_kg")[0][after]).max() < 25.0
    err = run.x[after, 0] - truth["theta1"][after]
    assert np.abs(err).max() < 0.1
    assert np.sqrt(np.mean((err / run.sigma[after, 0]) ** 2)) < 2.0
