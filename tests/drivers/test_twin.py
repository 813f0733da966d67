import math

import numpy as np
import pytest

from appliance.core.channels import CHANNELS
from appliance.core.errors import ConfigError
from drivers.twin.plant import plant_deriv, plant_run, stribeck_friction
from drivers.twin.source import TwinSettings, TwinSource, initial_state, plant_vector, simulate
from drivers.twin.work_cycle import work_cycle_commands
from observers.model import layout as L
from observers.model.geometry import lift_length, tilt_length
from tests.reference import kinetic_energy

START = (math.radians(15.0), math.radians(-100.0))


@pytest.fixture(scope="module")
def cycle(params):
    return simulate(TwinSettings(), params)


def run_plant(p, q0, cmds, nsub):
    out = np.empty((cmds.shape[0], L.NQ))
    plant_run(q0, cmds, 1e-3, nsub, p, np.ones(2), out)
    return out


def test_start_is_a_static_equilibrium(params):
    p = plant_vector(params, TwinSettings())
    q0 = initial_state(p, *START)
    d = np.empty(L.NQ)
    plant_deriv(q0, 0.0, 0.0, p, np.ones(2), d)
    assert np.abs(d).max() < 1e-6
    assert q0[L.Q_P1B] == q0[L.Q_P2A] == 30e5
    # the spec quotes 48.84 / 45.99 bar; this model's balance gives 48.14 / 47.36 bar, and the
    # spec's own cycle table (pB2 from 47 bar) agrees with the latter
    assert q0[L.Q_P1A] / 1e5 == pytest.approx(48.14, abs=0.05)
    assert q0[L.Q_P2B] / 1e5 == pytest.approx(47.36, abs=0.05)


def test_work_cycle_reproduces_the_reference_figures(cycle):
    # crane-model section 7, "Result with no payload"
    _, tr = cycle
    deg = np.degrees
    assert deg(tr["theta1"].min()) == pytest.approx(-11.7, abs=0.1)
    assert deg(tr["theta1"].max()) == pytest.approx(28.2, abs=0.1)
    assert deg(tr["theta2"].min()) == pytest.approx(-100.1, abs=0.1)
    assert deg(tr["theta2"].max()) == pytest.approx(-36.3, abs=0.1)
    assert np.abs(tr["omega1"]).max() == pytest.approx(0.152, abs=0.002)
    assert np.abs(tr["omega2"]).max() == pytest.approx(0.291, abs=0.002)
    assert deg(tr["theta1"][-1]) == pytest.approx(14.9, abs=0.1)
    assert deg(tr["theta2"][-1]) == pytest.approx(-100.1, abs=0.1)
    for c, lo, hi in (("p1a", 47, 114), ("p1b", 29, 112), ("p2a", 30, 81), ("p2b", 47, 123)):
        assert tr[c].min() / 1e5 == pytest.approx(lo, abs=0.7)
        assert tr[c].max() / 1e5 == pytest.approx(hi, abs=0.7)


def test_payload_cycle_stays_feasible(params):
    _, tr = simulate(TwinSettings(duration_s=20.0, payload_kg=200.0), params)
    assert tr["p1a"].max() < params["hydraulics.supply_pressure"]
    assert np.all(np.isfinite(tr["theta1"]))


def test_twin_converges_at_fourth_order(params):
    p = plant_vector(params, TwinSettings())
    q0 = initial_state(p, *START)
    cmds = work_cycle_commands(np.arange(9001) * 1e-3)  # through the first reach (0..9 s)
    ref = run_plant(p, q0, cmds, 32)
    errs = [np.abs(run_plant(p, q0, cmds, n)[:, 4:8] - ref[:, 4:8]).max() for n in (1, 2, 4)]
    assert errs[1] < 1e-4 * 1e5  # < 1e-4 bar at the default 2 substeps
    assert 10 < errs[0] / errs[1] < 22 and 10 < errs[1] / errs[2] < 22


def test_closed_valves_without_friction_oscillate_without_energy_growth(params):
    p = plant_vector(params, TwinSettings())
    p[L.FC] = p[L.FS] = p[L.SIGMA2] = 0.0
    q0 = initial_state(p, *START)
    q0[L.Q_OM1], q0[L.Q_OM2] = 0.02, -0.05  # a knock: both hydraulic springs ring
    out = run_plant(p, q0, np.zeros((3001, 2)), 2)
    ke = np.array([kinetic_energy(q[0], q[1], q[2], q[3], p) for q in out[::2]])
    first, last = ke[:300].max(), ke[-300:].max()
    assert first > 0.1
    assert last <= first * 1.01  # no growth (RK4 damps very slightly)
    assert last >= first * 0.9  # and no strong numerical damping either
    # the mode is the stiff hydraulic one: several oscillations in 3 s
    crossings = np.sum(np.diff(np.sign(out[:, L.Q_OM1])) != 0)
    assert crossings > 20


def test_stribeck_friction_law(p):
    vs = p[L.VS]
    assert stribeck_friction(vs, p) == pytest.approx(p[L.FS] + p[L.SIGMA2] * vs, rel=1e-3)
    assert stribeck_friction(-vs, p) == pytest.approx(-stribeck_friction(vs, p))
    assert stribeck_friction(0.0, p) == 0.0
    assert stribeck_friction(0.2, p) == pytest.approx(p[L.FC] + p[L.SIGMA2] * 0.2, rel=1e-2)


def test_same_seed_same_samples(params):
    a = simulate(TwinSettings(duration_s=2.0, seed=7, dropout=0.01), params)
    b = simulate(TwinSettings(duration_s=2.0, seed=7, dropout=0.01), params)
    c = simulate(TwinSettings(duration_s=2.0, seed=8, dropout=0.01), params)
    assert a[0].tobytes() == b[0].tobytes() and a[1].tobytes() == b[1].tobytes()
    assert a[0].tobytes() != c[0].tobytes()


def test_noiseless_sensors_read_the_truth(params, p):
    s, tr = simulate(TwinSettings(duration_s=1.0, noise_scale=0.0, bias_scale=0.0,
                                  quantise=False), params)
    assert np.array_equal(s["gyro1"], tr["omega1"])
    assert np.allclose(s["gyro2"], tr["omega1"] + tr["omega2"], rtol=0, atol=1e-15)
    assert np.array_equal(s["p2b"], tr["p2b"])
    assert s["s1"][500] == lift_length(tr["theta1"][500], p)[0]
    assert s["s2"][500] == tilt_length(tr["theta2"][500], p)[0]


def test_sensor_noise_bias_and_quantisation(params):
    s, tr = simulate(TwinSettings(duration_s=5.0, seed=3), params)
    gyro_err = s["gyro1"] - tr["omega1"]
    assert np.std(gyro_err) == pytest.approx(math.radians(0.1), rel=0.05)
    lsb = 250e5 / 4096
    assert np.allclose(s["p1a"] / lsb, np.round(s["p1a"] / lsb), atol=1e-6)
    p_err = s["p1a"] - tr["p1a"]
    assert abs(np.mean(p_err)) < 3 * 0.5e5  # a per-run bias of sigma 0.5 bar
    assert np.std(p_err) == pytest.approx(math.hypot(0.2e5, lsb / math.sqrt(12)), rel=0.1)
    res = 1e-5
    assert np.allclose(s["s1"] / res, np.round(s["s1"] / res), atol=1e-6)


def test_dropout_blanks_channels(params):
    s, _ = simulate(TwinSettings(duration_s=10.0, dropout=0.1), params)
    for c in CHANNELS:
        assert np.isnan(s[c]).mean() == pytest.approx(0.1, abs=0.01)


def test_spool_lag_smooths_the_commands(params):
    _, lag = simulate(TwinSettings(duration_s=4.0, spool_lag=True), params)
    _, nolag = simulate(TwinSettings(duration_s=4.0), params)
    assert not np.array_equal(lag["theta2"], nolag["theta2"])
    assert np.abs(lag["theta2"] - nolag["theta2"]).max() < math.radians(0.5)


@pytest.mark.parametrize("kw", [dict(duration_s=0), dict(substeps=0), dict(dropout=1.0),
                                dict(payload_kg=-1), dict(noise_scale=-1)])
def test_bad_settings_name_the_field(kw):
    with pytest.raises(ConfigError, match=f"'{next(iter(kw))}'"):
        TwinSettings(**kw)


def test_twin_source_streams_the_cycle(params):
    src = TwinSource(TwinSettings(duration_s=1.0), params)
    a, ta = src.read(600)
    b, tb = src.read(600)
    seq = np.concatenate([a["seq"], b["seq"]])
    assert np.array_equal(seq, np.arange(1200))
    assert np.all(np.diff(np.concatenate([a["t_ns"], b["t_ns"]])) == 1_000_000)
    whole, _ = simulate(TwinSettings(duration_s=1.0), params)
    assert np.array_equal(a["s1"], whole["s1"][:600])
    assert np.array_equal(b["s1"][:400], whole["s1"][600:1000])
    assert src.counters["received"] == 1200
    src.close()

