"""The particle filter's augmented unknowns (forces, payload, gyro biases): they change nothing
where they have no spread, they learn a gyro's bias and a payload, they keep the filter's
reproducibility, and the sigma reported for an unmeasured angle adds the consider term."""

from dataclasses import replace

import numpy as np
import pytest

from appliance.core.channels import STATE_NAMES, parse_sensor_set
from appliance.evaluate.suite import suite
from drivers.twin.conditions import payload_at
from drivers.twin.source import TwinSettings, simulate
from observers.estimate import estimate, prepare
from observers.kernels import pf as K
from observers.kernels.consider import balance_variance
from observers.kernels.mismatch import MC_FLOOR1, MC_FLOOR2, MC_TAU1, MC_TAU2
from observers.kernels.pf_run import doubt, spend_jitter
from observers.kernels.pf_unknowns import (
    CONSIDER_MEMORY_S,
    FS_CV,
    FS_UI,
    FS_UT,
    QA_SD,
    report_consider,
    report_unresolved_biases,
)
from observers.model import layout as L
from observers.model.dynamics import CRANE
from observers.model.params import load_params
from observers.pf import ParticleFilter
from observers.protocol import FLAG_MISMATCH
from observers.tuning import load_pf_tuning

ALL = parse_sensor_set("all")


@pytest.fixture(scope="module")
def twin_6s():
    """6 s of the cycle, no sensor biases (a test adds its own)."""
    return simulate(TwinSettings(seed=21, duration_s=6.0, bias_scale=0.0))


def _pf(tuning=None, n=512, seed=3, backend="serial"):
    return ParticleFilter(load_params(), tuning or load_pf_tuning(), particles=n, seed=seed,
                          backend=backend)


def _same(a, b):
    return all(np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True)
               for f in ("x", "P", "innovation", "nis", "ess", "flags", "augmented"))


def test_unknowns_without_spread_change_nothing_to_the_bit(twin_6s):
    """Columns for every unknown, all zero with no random walk, no jump and no consider term,
    give the 4-state filter's bits (what the CUDA library runs)."""
    sensors, _ = twin_6s
    u_hold, u_now, z, present, dt = (a[:2000] for a in prepare(sensors, ALL))
    plain = _pf()
    plain.start(z[0], present[0], u_now[0])
    ref = plain.run(u_hold, u_now, z, present, dt)
    assert plain.AA.shape[2] == 0
    wide = _pf()
    wide.AA = np.zeros((2, wide.n, K.NA))
    wide.start(z[0], present[0], u_now[0])
    run = wide.run(u_hold, u_now, z, present, dt)
    assert np.any(run.flags & K.FLAG_RESAMPLED)
    for f in ("x", "P", "innovation", "nis", "ess", "flags"):
        assert np.array_equal(getattr(ref, f), getattr(run, f), equal_nan=True), f
    assert not wide.AA.any()


def test_augmented_runs_reproduce_on_any_thread_count_and_sample_by_sample(twin_6s):
    sensors, _ = twin_6s
    u_hold, u_now, z, present, dt = (a[:1200] for a in prepare(sensors, ALL))
    runs = []
    for backend in ("serial", "parallel"):
        pf = _pf(n=700, backend=backend)
        pf.use_sensors(ALL)
        pf.start(z[0], present[0], u_now[0])
        runs.append(pf.run(u_hold, u_now, z, present, dt))
    assert _same(*runs)
    assert np.isfinite(runs[0].augmented).all()  # all four measured: all five carried
    live = _pf(n=700)
    live.use_sensors(ALL)
    live.start(z[0], present[0], u_now[0])
    for k in range(300):
        live.step(u_hold[k], z[k], present[k], dt[k])
        assert np.array_equal(live.x, runs[0].x[k]) and np.array_equal(live.P, runs[0].P[k])
    assert live.augmented()["payload_kg"][0] == runs[0].augmented[299, 0, 2]


def test_the_start_up_schedule_ends_at_the_same_step_in_any_batching(twin_6s):
    """The quicker bias walk of [pf.augment.start] (here 0.25 s) runs the steps that begin
    before its end: until then the filter gives the bits of one with that walk throughout,
    from there on others. Batches that end across the switch, and samples stepped one at a
    time, give the whole run's bits."""
    sensors, _ = twin_6s
    u_hold, u_now, z, present, dt = (a[:600] for a in prepare(sensors, ALL))
    t = load_pf_tuning()
    q_start = t.aug_bias_start[1]
    switch = int(np.searchsorted(np.cumsum(dt), 0.25, side="left")) + 1  # steps begun < 0.25 s
    assert 240 < switch < 260

    def filt(tuning, n=300):
        pf = _pf(tuning, n=n)
        pf.use_sensors(ALL)
        pf.start(z[0], present[0], u_now[0])
        return pf

    scheduled = t.with_values(aug_bias_start=(0.25, q_start))
    whole = filt(scheduled).run(u_hold, u_now, z, present, dt)
    quick = filt(t.with_values(aug_bias_start=(0.0, 0.0), aug_q_bias_angle_measured=q_start)
                 ).run(u_hold, u_now, z, present, dt)
    for f in ("x", "P", "augmented"):
        a, b = getattr(whole, f), getattr(quick, f)
        assert np.array_equal(a[:switch], b[:switch]), f
    assert not np.array_equal(whole.augmented[switch:], quick.augmented[switch:])
    pf = filt(scheduled)
    parts = [pf.run(*(a[i:j] for a in (u_hold, u_now, z, present, dt)))
             for i, j in [(0, 100), (100, switch + 7), (switch + 7, 600)]]  # one spans it
    assert np.array_equal(np.concatenate([r.x for r in parts]), whole.x)
    assert np.array_equal(np.concatenate([r.augmented for r in parts]), whole.augmented,
                          equal_nan=True)
    live = filt(scheduled)
    for k in range(switch + 20):
        live.step(u_hold[k], z[k], present[k], dt[k])
        assert np.array_equal(live.x, whole.x[k]) and np.array_equal(live.P, whole.P[k]), k


def test_a_gyro_bias_is_learnt_and_the_rate_freed_of_it():
    """Known answer: 3 mrad/s added to gyro1 of a bias-free twin's 20 s cycle, over four seeds
    of the filter. The bias estimate finds it once the crane has moved (at rest a bias and a
    rate differ only by the angle's slow drift) in at least three (measured from 10 s: -0.09,
    +0.17, 0.00 and +0.01 mrad/s off), its sigma well inside the prior's 3.5 mrad/s (0.70 to
    0.74) and covering the error (within 1.96 sigma on 0.94 to 0.99 of the steps); the rate
    is closer than without the unknowns, which carries the bias, in every run and by more
    than half in the median."""
    sensors, truth = simulate(TwinSettings(seed=21, duration_s=20.0, bias_scale=0.0))
    biased = sensors.copy()
    biased["gyro1"] += 3e-3
    late = slice(10_000, None)  # from 10 s
    err = {"auto": [], "off": []}
    found = 0
    covered = []
    for seed in (3, 4, 5, 6):
        for mode in ("auto", "off"):
            pf = _pf(load_pf_tuning().with_values(augment=mode), n=1024, seed=seed)
            run = estimate(pf, biased, ALL)
            err[mode].append(np.sqrt(np.mean((run.x[late, 1] - truth["omega1"][late]) ** 2)))
            if mode == "auto":
                b, sd = run.unknown("bias_gyro1")
                found += abs(np.median(b[late]) - 3e-3) < 1.2e-3
                assert np.median(sd[late]) < 1e-3
                covered.append(np.mean(np.abs(b[late] - 3e-3) <= 1.96 * sd[late]))
            else:
                assert run.unknown("bias_gyro1") is None
    assert found >= 3, found
    assert np.median(covered) >= 0.9, covered
    assert all(a < o for a, o in zip(err["auto"], err["off"], strict=True)), err
    assert np.median(err["auto"]) < 0.5 * np.median(err["off"]), err


def test_a_gyro_bias_is_held_within_its_bound(twin_6s):
    """A gyro reading 50 mrad/s off (14 sigma of its 3.5 mrad/s spec: a broken gyro, or a rate
    error a wrong load makes): each particle's bias stays within BIAS_BOUND prior sigmas, so
    the bias never takes up the whole offset, and what it cannot is flagged as a model
    mismatch instead of hidden."""
    from observers.kernels.pf_unknowns import BIAS_BOUND

    sensors, _ = twin_6s
    off = sensors.copy()
    off["gyro1"] += 0.05
    run = estimate(_pf(n=256), off, ALL)
    b, _ = run.unknown("bias_gyro1")
    bound = BIAS_BOUND * load_pf_tuning().aug_p0_sigma[2]
    assert np.nanmax(np.abs(b)) <= bound * (1 + 1e-12)
    assert np.nanmax(b) > 0.9 * bound  # it went as far as it may
    assert np.mean(run.flags[2000:] & FLAG_MISMATCH > 0) > 0.5


def test_a_filter_takes_its_biases_walk_from_each_sensor_set():
    """The quick walk where the gyro's angle is measured, set again whenever the sensor set
    changes, even to one that carries the same unknowns."""
    t = load_pf_tuning()
    pf = _pf(n=16)
    for name in ("all", "s1,gyro1,gyro2", "gyro1,s2", "all"):
        mask = parse_sensor_set(name)
        pf.use_sensors(mask)
        assert np.array_equal(pf.qa, t.aug_noise(pf.names, mask)[0]), name
    pf.use_sensors(parse_sensor_set("all"))
    assert pf.qa[K.A_B1] == pytest.approx(t.aug_q_bias_angle_measured ** 0.5)
    pf.use_sensors(parse_sensor_set("gyro1,s2"))
    assert pf.qa[K.A_B1] == pytest.approx(t.aug_q[2] ** 0.5)


def test_payload_is_found_after_a_log_is_gripped():
    """A 250 kg log gripped at 4 s, once the start-up schedule's 3 s are over, all four
    sensors, over four seeds of the filter: 3 s after the step the payload's median error is
    within a tenth of the log in every run (measured 11, 15, 10 and 5 kg; gripped at 3 s,
    as the schedule ends, 25, 5, 12 and 8; before the schedule, with the quick walk
    throughout, 23, 4, 5 and 8; 92, 36, 25 and 16 while the forces' and the payload's
    roughening let them drift along the balance's ridge), its sigma covering the error (3
    sigma) on nearly every step, and omega2 held in every run."""
    st = TwinSettings(seed=22, duration_s=10.0, payload_schedule=((4.0, 250.0),))
    sensors, truth = simulate(st)
    t = (truth["t_ns"] - truth["t_ns"][0]) * 1e-9
    true_kg = payload_at(0.0, st.payload_schedule, t)
    settled = t >= 7.0
    x_true = np.column_stack([truth[s] for s in STATE_NAMES])
    found, covered = 0, []
    for seed in (3, 4, 5, 6):
        run = estimate(_pf(n=1024, seed=seed), sensors, ALL)
        kg, sd = run.unknown("payload_kg")
        err = np.abs(kg - true_kg)[settled]
        found += np.median(err) <= 25.0
        covered.append(np.mean(err <= 3 * sd[settled]))
        assert np.sqrt(np.mean((run.x[:, 3] - x_true[:, 3]) ** 2)) < 0.01  # omega2 held
    assert found == 4, found
    assert min(covered) > 0.95, covered


def test_switching_sensors_keeps_shared_unknowns_and_drops_the_rest(twin_6s):
    sensors, _ = twin_6s
    u_hold, u_now, z, present, dt = (a[:500] for a in prepare(sensors, ALL))
    pf = _pf(n=256)
    pf.use_sensors(ALL)
    pf.start(z[0], present[0], u_now[0])
    pf.run(u_hold, u_now, z, present, dt)
    before = pf.AA[pf.st[4]].copy()
    pf.use_sensors(parse_sensor_set("gyro1,s2"))  # gyro2 off: its bias goes, s1 off: the forces
    now = pf.AA[pf.st[4]]
    assert pf.names == ("payload_kg", "bias_gyro1")
    kept = [K.A_MP, K.A_B1]
    np.testing.assert_array_equal(now[:, kept], before[:, kept])
    assert before[:, K.A_F1].any() and not now[:, [K.A_F1, K.A_F2, K.A_B2]].any()
    assert set(pf.augmented()) == {"payload_kg", "bias_gyro1"}
    assert pf.fs[K.FS_PB + 1] == 0.0
    pf.use_sensors(ALL)  # back on: its prior again (mean 0 in every particle, the variance
    assert not pf.AA[pf.st[4]][:, K.A_B2].any()  # shared: see kernels.pf's note)
    sd, sd_force = pf.tuning.aug_p0_sigma[2], pf.tuning.aug_p0_sigma[0]
    assert pf.fs[K.FS_PB + 1] == sd**2 and pf.augmented()["bias_gyro2"] == (0.0, sd)
    back = pf.AA[pf.st[4]]
    np.testing.assert_array_equal(back[:, kept], before[:, kept])
    assert np.std(back[:, K.A_F1]) > 0.5 * sd_force  # the forces: from their prior again


@pytest.mark.parametrize("sensor_set,joints", [("gyro1,s2", (0,)), ("gyro1,gyro2", (0, 2)),
                                               ("s2,gyro1,gyro2", (0,)), ("all", ())])
def test_reported_angle_variance_adds_the_consider_term(twin_6s, sensor_set, joints):
    """Known answer: the reported variance of an unmeasured angle is the cloud's plus the
    torque error over the balance's slope at the estimate (its unknowns' means), smoothed
    over CONSIDER_MEMORY_S (the angle carries an error made where the balance was flat
    through where it is steep: a suite run with gyro1,s2 was 0.16 rad off against an instant
    term of 0.03 there); the rates
    its gyros give, and their biases, take what the angle's drift leaves of each bias where
    the cloud holds less; the other entries are the cloud's own; the estimate itself is that
    of a filter without the terms."""
    sensors, _ = twin_6s
    mask = parse_sensor_set(sensor_set)
    u_hold, u_now, z, present, dt = (a[:800] for a in prepare(sensors, mask))
    tun = load_pf_tuning()
    runs = []
    for consider in (True, False):
        pf = _pf(tun, n=256)
        pf.use_sensors(mask)
        pf.start(z[0], present[0], u_now[0])
        if not consider:  # the same start, the term and the start's pose spread not reported
            pf.mcfg[[MC_TAU1, MC_TAU2, MC_FLOOR1, MC_FLOOR2]] = 0.0
        runs.append((pf, pf.run(u_hold, u_now, z, present, dt)))
    (pf, a), (_, b) = runs
    np.testing.assert_array_equal(a.x, b.x)
    # the balance's consider term at each estimate, smoothed over CONSIDER_MEMORY_S
    cv = np.zeros(2)
    for k in range(len(a.x)):
        x, aug = a.x[k], np.nan_to_num(a.augmented[k, 0])  # an unknown not carried is zero
        v = np.array(balance_variance(np.cos(x[0]), np.sin(x[0]), np.cos(x[2]), np.sin(x[2]),
                                      aug[K.A_F1], aug[K.A_F2], aug[K.A_MP], u_hold[k], pf.p,
                                      pf.mcfg[MC_TAU1], pf.mcfg[MC_TAU2], pf.bounds))
        cv = np.where(cv > 0, cv + min(dt[k] / CONSIDER_MEMORY_S, 1.0) * (v - cv), v)
    v1, v2 = cv
    expect = b.P[-1].copy()
    # with neither angle measured, never below the spread of the poses the pressures allow
    floor = pf.mcfg[[MC_FLOOR1, MC_FLOOR2]]
    assert (floor > 0).all() == (joints == (0, 2))
    expect[0, 0] = max(expect[0, 0] + v1, floor[0])
    expect[2, 2] = max(expect[2, 2] + v2, floor[1])
    # and the rates: what the drift of each unmeasured gyro's angle leaves of its bias, where
    # the cloud holds less
    ut, ui = pf.fs[FS_UT:FS_UT + 2], pf.fs[FS_UI:FS_UI + 2]
    assert (ut[0] > 0) == (0 in joints) and (ut[1] > 0) == (mask[L.GYRO2] and 2 in joints)
    both, tied = mask[L.GYRO2], mask[L.GYRO2] and joints == (0,)  # tied: b2 - b1 told
    pu = []
    for j in range(2):
        a_b, cloud = K.A_B1 + j, b.augmented[-1, 1, K.A_B1 + j]
        i = 0 if tied else j
        left = 1.0 / (1.0 / tun.aug_p0_sigma[2] ** 2 + ut[i] ** 3 / (2 * ui[i])) if ut[i] else 0
        pu.append(max(left - cloud, 0.0) if np.isfinite(cloud) else 0.0)
        np.testing.assert_allclose(np.nan_to_num(a.augmented[-1, 1, a_b]),
                                   np.nan_to_num(cloud) + pu[j], rtol=1e-13)
    assert (pu[0] > 0) == (0 in joints)  # the cloud has let go of it within 0.8 s
    expect[1, 1] += pu[0]
    if both and not tied:
        expect[3, 3] += pu[1] + pu[0]
        expect[1, 3] -= pu[0]
        expect[3, 1] -= pu[0]
    np.testing.assert_allclose(a.P[-1], expect, rtol=1e-13, atol=0.0)
    assert (v1 > 0) == (0 in joints) and (v2 > 0) == (2 in joints)
    assert pf.mcfg[MC_TAU1] == (0.0 if mask[L.S1] else tun.torque_error[0])


def test_an_unresolved_bias_adds_what_the_drift_leaves_to_its_rates():
    """Known answer: a gyro bias learnt only through its angle's drift against a balance whose
    consider variance is v on average over T seconds is told to 1 / (1 / prior + T^2 /
    (2 v)); its reported variance is raised to that where the cloud's is less, and the
    rates take the same raise (omega1 = gyro1 - b1, omega2 = gyro2 - b2 - omega1), except
    that with theta2 measured gyro2 - gyro1 tells b2 - b1, so b2 takes b1's and omega2
    nothing; a bias whose angle is measured (v = 0) or not carried adds nothing."""
    prior, dt = 3.5e-3, 1e-3
    qa = np.zeros(K.NQA)
    qa[QA_SD + K.A_B1] = qa[QA_SD + K.A_B2] = prior
    steps = 20_000
    for gyro2, v2 in ((True, 0.0), (True, 0.04), (False, 0.04)):
        fs = np.zeros(K.NFS)
        fs[K.FS_PB] = fs[K.FS_PB + 1] = 1e-8
        if not gyro2:  # bias 2 not carried
            fs[K.FS_PB + 1] = 0.0
        for i in range(steps):  # the balance's variance going from 0.005 to 0.015 rad^2
            v1 = 0.005 + 0.01 * i / (steps - 1)
            out_p, out_aug = np.zeros((1, 4, 4)), np.zeros((1, 2, K.NA))
            report_unresolved_biases(out_p, out_aug, 0, fs, qa, v1, v2, dt)
        t = steps * dt
        u1 = 1.0 / (1.0 / prior ** 2 + t * t / (2 * 0.01))
        u2 = 1.0 / (1.0 / prior ** 2 + t * t / (2 * (0.01 + v2))) if gyro2 else 0.0
        tied = gyro2 and v2 == 0.0  # theta2 measured: gyro2 - gyro1 tells b2 - b1
        assert out_aug[0, 1, K.A_B1] == pytest.approx(u1, rel=1e-3)
        assert out_aug[0, 1, K.A_B2] == pytest.approx(u2, rel=1e-3)  # u1 where tied
        expect = np.zeros((4, 4))
        expect[1, 1] = u1
        if gyro2 and not tied:  # omega2 = gyro2 - b2 - omega1
            expect[3, 3] = u2 + u1
            expect[1, 3] = expect[3, 1] = -u1
        np.testing.assert_allclose(out_p[0], expect, rtol=1e-3, atol=1e-20)
        assert np.all(np.linalg.eigvalsh(out_p[0]) >= -1e-20)  # a covariance it adds
        # a cloud that still holds more than the drift leaves is reported as it is
        held = np.zeros((1, 2, K.NA))
        held[0, 1, K.A_B1] = held[0, 1, K.A_B2] = 2 * u1
        out_p = np.zeros((1, 4, 4))
        report_unresolved_biases(out_p, held, 0, fs, qa, 0.01, v2, dt)
        assert held[0, 1, K.A_B1] == 2 * u1 and out_p[0, 1, 1] == 0.0
    fs = np.zeros(K.NFS)
    fs[K.FS_PB] = fs[K.FS_PB + 1] = 1e-8
    out_p, out_aug = np.zeros((1, 4, 4)), np.zeros((1, 2, K.NA))
    report_unresolved_biases(out_p, out_aug, 0, fs, qa, 0.0, 0.0, dt)  # both angles measured
    assert not out_p.any() and not out_aug.any() and not fs[FS_UT:FS_UI + 2].any()


def test_an_unmeasured_angles_gyro_bias_is_reported_as_uncertain_as_it_is():
    """gyro1,s2 on the suite's first crane (seed 101, its gyro1 biased by -2.8 mrad/s, near
    its spec's sigma), 20 s: with theta1 known only through the balance the cloud learns
    little of the bias, and the rate's sigma says so. Over the last 10 s the rate's miss is
    within about one reported sigma (it was 2.6: the cloud's own spread of 1 mrad/s
    against a 2.7 mrad/s miss), and the bias's sigma stays near its prior at first."""
    sensors, truth = simulate(TwinSettings(seed=101, duration_s=20.0))
    run = estimate(_pf(n=1024, seed=101), sensors, parse_sensor_set("gyro1,s2"))
    late = slice(10_000, None)
    z = (run.x[late, 1] - truth["omega1"][late]) / np.sqrt(run.P[late, 1, 1])
    assert np.sqrt(np.mean(z ** 2)) < 1.5, np.sqrt(np.mean(z ** 2))
    _, sd = run.unknown("bias_gyro1")
    assert 2e-3 < np.median(sd[1:2000]) <= load_pf_tuning().aug_p0_sigma[2]


def test_mismatch_is_raised_where_the_model_cannot_explain_the_data():
    """As the UKF's monitor (test_augment): a 400 kg log the crane's 4 states cannot explain
    raises the flag, and stays raised; without the monitor nothing is flagged."""
    sensors, _ = simulate(TwinSettings(seed=13, duration_s=8.0, payload_kg=400.0))
    mask = parse_sensor_set("gyro1,s2")
    plain = load_pf_tuning().as_the_gpu_runs()
    flagged_pf = _pf(plain.with_values(consistency=load_pf_tuning().consistency), n=1024)
    flagged = estimate(flagged_pf, sensors, mask)
    blind_pf = _pf(plain, n=1024)
    blind = estimate(blind_pf, sensors, mask)
    assert np.mean(flagged.flags[3000:] & FLAG_MISMATCH > 0) > 0.9 and flagged_pf.mismatch
    assert not (blind.flags & FLAG_MISMATCH).any() and not blind_pf.mismatch


def test_a_raised_mismatch_widens_the_report_and_the_next_steps_noise():
    """While raised, estimate k's covariance is scaled by the monitor's factor f, and the
    next step's noise variance of each state grows by (f - 1) times its variance (the
    cloud is spread, not only the report); then the widening is spent."""
    fs = np.zeros(K.NFS)
    fs[K.FS_MON:K.FS_MON + 2] = 6.0, 1.0  # the window at twice the raising level
    mcfg = np.array([0.5, 3.0, 1.5, 1.01, 0.0, 0.0])
    cov = np.array([[4.0, 1.0, 0, 0], [1.0, 9.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 2.0]]) * 1e-6
    out_x, out_p = np.zeros((1, 4)), cov[None].copy()
    mask = np.ones(4, np.bool_)
    flag = doubt(0, out_x, out_p, np.zeros((1, 2, K.NA)), 0, fs, 0, np.zeros(4),
                 load_params().vector(), np.zeros(K.NQA), mcfg, np.zeros(5), 24.0, mask, 1e-3)
    assert flag == FLAG_MISMATCH
    f = 1.01  # the window's excess (2) capped at widen_per_step
    np.testing.assert_allclose(out_p[0], f * cov, rtol=1e-15)
    np.testing.assert_allclose(fs[K.FS_WIDEN:K.FS_WIDEN + 4], (f - 1) * np.diag(cov),
                               rtol=1e-12)
    qsd, sd = np.array([1e-3, 2e-2, 1e-3, 1e-1]), np.zeros(7)
    K.process_sd(qsd, np.zeros(K.NQA), fs, 1e-3, sd)
    np.testing.assert_allclose(sd[:4] ** 2, qsd ** 2 * 1e-3 + (f - 1) * np.diag(cov),
                               rtol=1e-12)
    spend_jitter(fs)
    assert not fs[K.FS_WIDEN:K.FS_WIDEN + 4].any()


def test_a_raised_mismatch_spreads_an_unmeasured_angle_over_what_the_balance_allows(twin_6s):
    """Known answer: with theta1 unmeasured the next step's noise of theta1 grows by (f - 1)
    times its reported variance, the consider term's share included, not the cloud's alone:
    a cloud on a wrong pose is a few mrad wide, and 1% of that a step never reaches the
    true one."""
    sensors, truth = twin_6s
    mask = parse_sensor_set("gyro1,s2")
    u_hold = prepare(sensors, mask)[0]
    pf = _pf()
    pf.use_sensors(mask)
    fs = np.zeros(K.NFS)
    fs[K.FS_MON:K.FS_MON + 2] = 6.0, 1.0  # the window at twice the raising level
    mcfg = pf.mcfg.copy()
    mcfg[:4] = 0.5, 3.0, 1.5, 1.01
    assert mcfg[MC_TAU1] > 0.0 and mcfg[MC_TAU2] == 0.0
    cov = np.diag([4.0, 9.0, 1.0, 2.0]) * 1e-6
    k = 2000
    out_x = np.array([[truth[s][k] for s in STATE_NAMES]])
    out_p = cov[None].copy()
    doubt(CRANE, out_x, out_p, np.zeros((1, 2, K.NA)), 0, fs, 0, u_hold[k], pf.p,
          np.zeros(K.NQA), mcfg, pf.bounds, 24.0, mask, 1e-3)
    f = 1.01
    v1 = out_p[0, 0, 0] - f * cov[0, 0]  # the consider term's share of theta1's variance
    assert v1 > 100 * cov[0, 0]
    np.testing.assert_allclose(fs[K.FS_WIDEN:K.FS_WIDEN + 4],
                               (f - 1) * (np.diag(cov) + [v1, 0, 0, 0]), rtol=1e-12)


def test_an_angle_a_sensor_stops_measuring_takes_its_consider_term_at_once(twin_6s):
    """Known answer, each angle's smoothing on its own: where s2 was just switched off (theta2
    had no consider term) theta2 reports the balance's term at once, not one that grows from
    zero over CONSIDER_MEMORY_S, while theta1 (unmeasured before too) keeps smoothing; and
    where s1 measures theta1 again, its term is gone at once."""
    sensors, truth = twin_6s
    mask = parse_sensor_set("gyro1,gyro2")
    u = prepare(sensors, mask)[0][2000]
    pf = _pf()
    pf.use_sensors(mask)
    mcfg = pf.mcfg.copy()
    mcfg[[MC_FLOOR1, MC_FLOOR2]] = 0.0
    assert mcfg[MC_TAU1] > 0.0 and mcfg[MC_TAU2] > 0.0
    x = np.array([truth[s][2000] for s in STATE_NAMES])
    v = balance_variance(np.cos(x[0]), np.sin(x[0]), np.cos(x[2]), np.sin(x[2]), 0.0, 0.0,
                         0.0, u, pf.p, mcfg[MC_TAU1], mcfg[MC_TAU2], pf.bounds)
    assert min(v) > 0.0
    fs = np.zeros(K.NFS)
    fs[FS_CV] = 4.0 * v[0]  # theta1's term as smoothed so far; theta2 was measured
    g = 1e-3 / CONSIDER_MEMORY_S
    got = report_consider(x[None], np.zeros((1, 4, 4)), 0, fs, 0, u, pf.p, mcfg, pf.bounds,
                          1.0, 1e-3)
    np.testing.assert_allclose(got, [4.0 * v[0] + g * (v[0] - 4.0 * v[0]), v[1]],
                               rtol=1e-15)
    mcfg[MC_TAU1] = 0.0  # s1 measures theta1 again
    got = report_consider(x[None], np.zeros((1, 4, 4)), 0, fs, 0, u, pf.p, mcfg, pf.bounds,
                          1.0, 1e-3)
    np.testing.assert_allclose(got, [0.0, v[1]], rtol=1e-15)
    assert fs[FS_CV] == 0.0


def test_a_cloud_on_a_wrong_pose_finds_the_crane_again():
    """The suite's second crane (seed 101, a perturbed plant, no payload), gyro1,s2: within a
    second the cloud settled on a wrong root of the balance (theta1 0.6 rad off, the payload
    at its floor) and lost the data from 3 s on (NIS per channel 180 to 3,000 from 3 to 8 s,
    hundreds until the end). With the mismatch spreading theta1 over what the balance allows
    it finds the crane again by 6 s."""
    run = suite()[1]
    assert run.name == "seed 101, payload none, wear new, perturbed"
    sensors, truth = simulate(replace(run.settings, duration_s=12.0))
    res = estimate(_pf(n=1024, seed=101), sensors, parse_sensor_set("gyro1,s2"))
    late = slice(6000, None)
    assert np.nanmean(res.nis[late]) / 2 < 3.0, np.nanmean(res.nis[late]) / 2
    err = res.x[late, 0] - truth["theta1"][late]
    assert np.max(np.abs(err)) < 0.25, np.max(np.abs(err))


def test_a_collapsed_cloud_at_one_wrong_rate_is_spread_again():
    """Every particle at the rate bound, a rate no gyro measures: each collapse redraws the
    angles around s1 and s2 and spreads the rates (pf.RECOVER_RATE_SPREAD), so the cloud
    finds the rates again instead of collapsing at every step."""
    sensors, truth = simulate(TwinSettings(seed=21, duration_s=3.0, bias_scale=0.0))
    mask = parse_sensor_set("s1,s2")
    u_hold, u_now, z, present, dt = prepare(sensors, mask)
    pf = _pf(load_pf_tuning().as_the_gpu_runs(), n=1024)
    pf.start(z[0], present[0], u_now[0])
    pf.run(*(a[:500] for a in (u_hold, u_now, z, present, dt)))
    pf.X[:, 1], pf.X[:, 3] = pf.bounds[4], -pf.bounds[4]
    run = pf.run(*(a[500:] for a in (u_hold, u_now, z, present, dt)))
    assert np.any(run.flags & K.FLAG_RECOVERED)
    err = run.x[1000:] - np.column_stack([truth[k] for k in STATE_NAMES])[1500:]
    assert np.sqrt(np.mean(err[:, 1] ** 2)) < 0.02 and np.sqrt(np.mean(err[:, 3] ** 2)) < 0.05
    assert np.count_nonzero(run.flags[1000:] & K.FLAG_RECOVERED) < 10
