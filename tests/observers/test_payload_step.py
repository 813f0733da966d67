"""The payload-step detector: in the UKF a log gripped goes into the payload, not into the
lumped forces and the wear; in the particle filter the payloads jump more often while it is
raised, so that the cloud finds the load; both stay as they were where nothing changes."""

import dataclasses

import numpy as np
import pytest

from appliance.core.channels import STATE_NAMES, parse_sensor_set
from appliance.evaluate.metrics import coverage, nees
from drivers.twin.conditions import payload_at
from drivers.twin.source import TwinSettings, simulate
from observers.estimate import estimate
from observers.kernels import mismatch as M
from observers.kernels import ukf_consistency as C
from observers.kernels import ukf_work as W
from observers.model.params import load_params
from observers.pf import ParticleFilter
from observers.tuning import load_pf_tuning, load_tuning
from observers.ukf import Ukf


def _detector(q=4.0):
    """mon, mcfg and an augmented P (crane + payload at index 4) for the kernel alone."""
    mon = np.zeros(C.MON_SIZE)
    mon[C.MON_STEP] = 1.0
    mcfg = np.zeros(M.MC_SIZE)
    mcfg[M.MC_STEP_WEIGHT:M.MC_STEP_Q + 1] = (0.05, 2.0, 1.2, q)
    aug = np.full(W.NA, -1, dtype=np.int64)
    aug[W.A_MP] = 4
    P = np.eye(5) * 0.5 + 0.1
    return mon, mcfg, aug, P


ALL = np.ones(4, dtype=bool)


def _feed(nis_per_channel, mon, mcfg, aug, P, mask=ALL, dt=1e-3):
    """Steps with these NIS per channel; whether the detector was raised after each."""
    raised = []
    for v in nis_per_channel:
        C.follow_payload_step(mon, mcfg, v * mask.sum(), mask, dt, P, aug)
        raised.append(mon[C.MON_STEP + 1] != 0.0)
    return np.array(raised)


def test_the_payload_walks_only_while_the_short_window_is_raised():
    """NIS about 1 per channel: nothing moves. A burst of 20 per channel raises it within a few
    steps; while raised the payload's variance (only it) grows by q dt a step; once the
    innovations are explained again the window falls below clear and the walk ends."""
    mon, mcfg, aug, P = _detector()
    before = P.copy()
    assert not _feed(np.full(500, 1.0), mon, mcfg, aug, P).any()
    assert np.array_equal(P, before)
    raised = _feed(np.full(20, 20.0), mon, mcfg, aug, P)
    assert raised[-1] and raised.argmax() < 10
    grown = P - before
    n_raised = raised.sum()
    assert grown[4, 4] == pytest.approx(4.0 * 1e-3 * n_raised)
    grown[4, 4] = 0.0
    assert not grown.any()  # the crane's and the cross terms are untouched
    after = _feed(np.full(500, 1.0), mon, mcfg, aug, P)
    assert after[0] and not after[-1]  # hysteresis: it stays raised until below clear
    walked = P[4, 4] - before[4, 4]
    assert walked == pytest.approx(4.0 * 1e-3 * (n_raised + after.sum()))


@pytest.mark.parametrize("case", ["off", "no payload", "no channel", "nan"])
def test_the_detector_does_nothing_off_without_a_payload_or_a_measurement(case):
    mon, mcfg, aug, P = _detector(q=0.0 if case == "off" else 4.0)
    if case == "no payload":
        aug[W.A_MP] = -1
    mask = np.zeros(4, dtype=bool) if case == "no channel" else np.ones(4, dtype=bool)
    before, mon0 = P.copy(), mon.copy()
    for _ in range(50):
        C.follow_payload_step(mon, mcfg, np.nan if case == "nan" else 80.0, mask, 1e-3, P, aug)
    assert np.array_equal(P, before) and np.array_equal(mon, mon0)


def test_a_log_gripped_on_a_worn_crane_goes_into_the_payload():
    """A worn lift cylinder (friction x3), a 250 kg log gripped at 8 s with the crane at rest,
    the boom moving again at 11 s; all four sensors. Without the detector the lumped lift
    force and the wear took a share of the grip (about 1 kN) and gave it back when the boom
    moved: the payload 12 kg off 3 s after the grip. With it (and the forces held at the
    step) the payload stays within 10 kg from 3 s after the grip."""
    st = TwinSettings(seed=103, duration_s=16.0, payload_schedule=((8.0, 250.0),),
                      friction_scale=(3.0, 1.0))
    sensors, truth = simulate(st)
    t = (truth["t_ns"] - truth["t_ns"][0]) * 1e-9
    true_kg = payload_at(0.0, st.payload_schedule, t)
    shipped = load_tuning()
    assert shipped.payload_step[3] > 0
    worst = {}
    for name, tuning in (("shipped", shipped), ("off", dataclasses.replace(
            shipped, payload_step=shipped.payload_step[:3] + (0.0,), payload_hold_nis=0.0))):
        run = estimate(Ukf(load_params(), tuning), sensors, parse_sensor_set("all"))
        kg = run.unknown("payload_kg")[0]
        worst[name] = np.abs(kg - true_kg)[t >= 11.0].max()
    assert worst["shipped"] <= 10.0 < worst["off"], worst


def test_a_grip_on_a_perturbed_crane_is_not_taken_by_the_forces():
    """One of the held-out cranes (seed 202, its plant perturbed, new cylinders, tared at its
    commissioning) grips a 250 kg log at 8 s; all four sensors. Updated freely at the grip,
    the lift's lumped force and its wear took a share of it that they kept for seconds: the
    payload 25 kg short 4 s later. Held while the detector is raised, 8 kg; held also on the
    grip's first steps (NIS per channel above hold_nis, before the detector's window has
    risen), 4 kg."""
    from appliance.evaluate.runner import commissioning_tare

    st = TwinSettings(seed=202, duration_s=16.0, payload_schedule=((8.0, 250.0),),
                      perturbation=1.0)
    sensors, truth = simulate(st)
    t = (truth["t_ns"] - truth["t_ns"][0]) * 1e-9
    true_kg = payload_at(0.0, st.payload_schedule, t)
    params = load_params().with_tare(commissioning_tare(202, 1.0), "test")
    shipped = load_tuning()
    assert shipped.payload_hold_nis > 0.0
    worst = {}
    for name, hold in (("shipped", shipped.payload_hold_nis), ("window", 1e9), ("off", 0.0)):
        tuning = dataclasses.replace(shipped, payload_hold_nis=hold)
        kg = estimate(Ukf(params, tuning), sensors, parse_sensor_set("all")).unknown(
            "payload_kg")[0]
        worst[name] = np.abs(kg - true_kg)[t >= 11.0].max()
    assert worst["shipped"] < worst["window"] <= 10.0 < 20.0 < worst["off"], worst


@pytest.mark.parametrize("sensor_set, holds", [("all", True), ("s1,s2", True),
                                                ("gyro1,s2", False), ("s2,gyro1,gyro2", False),
                                                ("gyro1,gyro2", False)])
def test_the_forces_are_held_at_a_step_only_where_both_angles_are_measured(sensor_set, holds):
    """Where an angle is unmeasured, a force held at a step leaves its torque to that angle
    too (gyro1,s2 on the suite: the worst run's NEES coverage 0.79 to 0.58)."""
    ukf = Ukf(load_params(), load_tuning())
    ukf.use_sensors(parse_sensor_set(sensor_set))
    assert ukf.mcfg[M.MC_HOLD_NIS] == (load_tuning().payload_hold_nis if holds else 0.0)


def _pf(tuning, sensors):
    pf = ParticleFilter(load_params(), tuning, 1024, seed=102, backend="serial")
    return estimate(pf, sensors, parse_sensor_set("all"))


def test_the_particle_filter_finds_a_gripped_log_with_the_detector():
    """A worn crane grips a 250 kg log at 8 s (all four sensors). With the payload's jumps at
    5 a second and gyro biases that walk at 1e-6 rad^2/s^3 where their angle is measured
    from the start (no start-up schedule), the cloud stays sure of the wrong load for
    seconds: its NEES in the band on 0.08 of the 3 s after the grip. While the detector is
    raised the payloads jump at 300 a second, and the NEES is in the band on 0.94 of them.
    Before the grip nothing raised it: the estimates are the same to the bit. The shipped
    tuning (a quicker walk for the first 3 s) has found the biases by the grip, and is in the
    band after it (0.96; the detector is not raised on this crane)."""
    st = TwinSettings(seed=102, duration_s=14.0, payload_schedule=((8.0, 250.0), (30.0, 0.0)),
                      friction_scale=(3.0, 1.0))  # the start of the suite's crane 18
    sensors, truth = simulate(st)
    t = (truth["t_ns"] - truth["t_ns"][0]) * 1e-9
    x_true = np.column_stack([truth[s] for s in STATE_NAMES])
    shipped = load_pf_tuning()
    assert shipped.aug_q_bias_angle_measured == 1e-6 and shipped.aug_bias_start[0] > 0.0
    slow = shipped.with_values(aug_bias_start=(0.0, 0.0))
    off = dataclasses.replace(slow, payload_step=slow.payload_step[:3] + (0.0,))
    on_run, off_run = _pf(slow, sensors), _pf(off, sensors)
    before = t < 8.0
    assert np.array_equal(on_run.x[before], off_run.x[before])
    after = (t >= 8.0) & (t < 11.0)
    runs = (("on", on_run), ("off", off_run), ("shipped", _pf(shipped, sensors)))
    share = {name: coverage(nees(run.x, run.P, x_true)[after], 4) for name, run in runs}
    assert share["on"] > 0.85 and share["off"] < 0.3 and share["shipped"] > 0.85, share
