"""The tare: a crane's own mass error, read with the grapple empty, folded into its model, and
kept in its parameter file (appliance.tare, ``boomstate tare``); the suite's commissioning."""

import json

import numpy as np
import pytest

from appliance.cli.main import main
from appliance.core.errors import ConfigError, RecordingError
from appliance.evaluate.runner import COMMISSION_SEED_OFFSET, commissioning_tare, evaluate_run
from appliance.evaluate.suite import SuiteRun
from appliance.recording.files import load
from appliance.tare import measure_tare, without_table, write_tare
from drivers.twin.source import TwinSettings, plant_params, simulate
from observers.estimate import estimate
from observers.factory import make_observer
from observers.model import layout as L
from observers.model.params import TARE_KEY, load_params
from tests.files import edited_copy
from tests.observers.test_params import SHIPPED

#: seed 103's perturbed plant: its jib and boom read as 13 kg at the tip when empty
CRANE = 103


def empty_cycle(sensor_seed: int, **kw) -> np.ndarray:
    """The work cycle of the perturbed crane CRANE, the grapple empty, sensors of one draw."""
    sensors, _ = simulate(TwinSettings(seed=sensor_seed, plant_seed=CRANE, perturbation=1.0,
                                       **kw))
    return sensors


def test_a_tare_is_the_jibs_own_mass_at_its_centre(params):
    p0, pt = params.vector(), params.with_tare(-20.0, "test").vector()
    assert np.array_equal(params.with_tare(0.0, "test").vector(), p0)  # 0: the crane untared
    assert pt[L.M2] == pytest.approx(p0[L.M2] - 20.0)
    assert (pt[L.CM2X], pt[L.CM2Y]) == (p0[L.CM2X], p0[L.CM2Y])  # where the jib's mass is
    assert pt[L.I2] == p0[L.I2]  # its inertia the model's: the tare tells the static moment
    assert pt[L.M1] == p0[L.M1]
    # a payload folds onto the tared jib as onto the model's
    both = params.with_payload(100.0).with_tare(-20.0, "test").vector()
    like = params.with_values(bodies__jib_mass=params["bodies.jib_mass"] - 20.0).with_payload(
        100.0).vector()
    assert np.array_equal(both, like)
    with pytest.raises(ConfigError, match=r"'calibration\.jib_mass_offset' must lie within "
                                          r"\+-78\.9 kg"):
        params.with_tare(80.0, "test")


def test_a_parameter_file_carries_its_tare_and_a_bad_one_is_named(tmp_path):
    end = 'pressure_bits = { value = 12'
    text = SHIPPED.read_text()
    assert end in text and "[calibration]" not in text
    f = tmp_path / "crane.toml"
    f.write_text(text + '\n[calibration]\njib_mass_offset = { value = -12.5, unit = "kg", '
                 'source = "measured" }\n')
    got = load_params(f)
    assert got.tare_kg == -12.5 and got.sources[TARE_KEY] == "measured"
    assert load_params().tare_kg == 0.0 and TARE_KEY not in load_params().values
    table = '\n[calibration]\njib_mass_offset = {{ value = {}, unit = "kg", source = "x" }}\n'
    f.write_text(text + table.format(250))
    with pytest.raises(ConfigError, match=r"crane\.toml: 'calibration\.jib_mass_offset' must lie"):
        load_params(f)
    f.write_text(text + table.format('"a"'))
    with pytest.raises(ConfigError, match=r"'calibration\.jib_mass_offset' must be a finite"):
        load_params(f)


def test_the_tare_takes_the_cranes_own_mass_error_out_of_the_payload(params):
    """Commissioned on one day (one sensor draw), the crane reads its tare, close to its jib's
    own error (+27 kg: 17 % heavier; its boom is 6.5 % heavier too); tared, an empty cycle on
    another day reads near nothing, and a 250 kg log reads 250 kg where untared it read
    13 kg more."""
    jib = plant_params(params, TwinSettings(seed=CRANE, perturbation=1.0))["bodies.jib_mass"]
    assert jib - params["bodies.jib_mass"] == pytest.approx(27.1, abs=0.1)
    first = measure_tare(empty_cycle(CRANE + COMMISSION_SEED_OFFSET), params)
    assert 9.0 < first.reading_kg < 17.0 and abs(first.residual_kg) <= 0.2
    assert 15.0 < first.tare_kg < 30.0 and 1 < first.passes <= 8
    assert first.p10_kg < first.residual_kg < first.p90_kg and first.sigma_kg > 0
    assert first.sensors == "s1,s2,gyro1,gyro2" and first.seconds == pytest.approx(37.0)
    tared = params.with_tare(first.tare_kg, "test")
    again = measure_tare(empty_cycle(7), tared)
    assert abs(again.reading_kg) < 3.0  # another day's sensors: their biases read as a kg or two
    assert again.previous_kg == first.tare_kg and abs(again.residual_kg) <= 0.2
    log = TwinSettings(seed=CRANE, perturbation=1.0, payload_schedule=((8.0, 250.0), (30.0, 0.0)))
    sensors, truth = simulate(log)
    t = (truth["t_ns"] - truth["t_ns"][0]) * 1e-9
    held = (t > 11.0) & (t < 30.0)
    errors = []
    for crane in (params, tared):
        est = estimate(make_observer("ukf", params=crane), sensors,
                       np.ones(4, dtype=bool)).unknown("payload_kg")[0]
        errors.append(float(np.median(est[held])) - 250.0)
    assert errors[0] > 9.0 and abs(errors[1]) < 4.0


def test_a_tare_is_refused_where_the_grapple_held_a_log_or_the_data_cannot_tell(params):
    with pytest.raises(RecordingError, match="was the grapple empty"):
        measure_tare(empty_cycle(5, payload_kg=250.0), params)
    short = empty_cycle(5, duration_s=8.0)
    with pytest.raises(RecordingError, match=r"needs 13 s .* holds 8\.0 s"):
        measure_tare(short, params)
    blind = empty_cycle(5, duration_s=14.0)
    blind["s1"] = np.nan
    with pytest.raises(RecordingError, match="needs both cylinder positions.* no s1"):
        measure_tare(blind, params)


def test_writing_a_tare_replaces_the_calibration_and_keeps_the_rest(tmp_path, params):
    t = measure_tare(empty_cycle(CRANE + COMMISSION_SEED_OFFSET, duration_s=14.0), params)
    out = tmp_path / "crane.toml"
    write_tare(None, out, t, "first")
    once = load_params(out)
    assert once.tare_kg == round(t.tare_kg, 2) and once.sources[TARE_KEY] == "first"
    assert {k: v for k, v in once.values.items() if k != TARE_KEY} == params.values
    write_tare(out, out, t, "second")  # in place: one calibration table, the new source
    text = out.read_text()
    assert text.count("[calibration]") == 1 and load_params(out).sources[TARE_KEY] == "second"
    assert without_table(text, "calibration").rstrip() == SHIPPED.read_text().rstrip()
    assert [p.name for p in tmp_path.iterdir()] == ["crane.toml"]  # no temporary left


def test_boomstate_tare_reads_a_recording_writes_the_file_and_the_next_reading_is_near_zero(
        tmp_path, capsys):
    rec, crane = tmp_path / "empty.mcap", tmp_path / "crane.toml"
    assert main(["sim", "--out", str(rec), "--seed", "11", "--plant-seed", str(CRANE),
                 "--perturb", "1", "--duration", "20"]) == 0
    capsys.readouterr()
    assert main(["tare", str(rec), "--write", str(crane)]) == 0
    out = capsys.readouterr().out
    assert "the empty crane reads" in out and f"written to {crane}" in out
    first = load_params(crane).tare_kg
    assert 15.0 < first < 30.0
    assert main(["tare", str(rec), "--params", str(crane), "--json"]) == 0
    again = json.loads(capsys.readouterr().out)
    assert abs(again["reading_kg"]) <= 0.2 and again["previous_kg"] == first
    assert again["passes"] == 1
    est = tmp_path / "est.mcap"
    assert main(["estimate", str(rec), "--sensors", "all", "--params", str(crane),
                 "--out", str(est)]) == 0
    assert f"the crane tared: its jib {first:+.2f} kg" in capsys.readouterr().out
    assert load(est).metadata["observer_crane"][TARE_KEY] == repr(first)  # what it ran with
    bad = edited_copy(SHIPPED, tmp_path, 'jib_mass = { value = 157.87', 'jib_mass = { value = -1')
    assert main(["tare", str(rec), "--params", str(bad)]) == 2
    assert "'bodies.jib_mass' must be > 0" in capsys.readouterr().err


def test_the_suites_cranes_are_tared_on_other_sensor_draws_before_they_are_judged():
    settings = TwinSettings(seed=CRANE, perturbation=1.0, duration_s=2.0)
    run = SuiteRun("seed 103, perturbed", settings)
    tare = commissioning_tare(CRANE, 1.0)
    assert tare == measure_tare(empty_cycle(CRANE + COMMISSION_SEED_OFFSET, duration_s=40.0),
                                load_params()).tare_kg
    assert plant_params(load_params(), settings) == plant_params(
        load_params(), TwinSettings(seed=CRANE + COMMISSION_SEED_OFFSET, plant_seed=CRANE,
                                    perturbation=1.0))  # the same crane
    tared, = evaluate_run(run, ("ukf",), ("all",), 0)
    untared, = evaluate_run(run, ("ukf",), ("all",), 0, tare=False)
    assert tared["tare_kg"] == tare and untared["tare_kg"] == 0.0
    assert tared["rmse"] != untared["rmse"]
