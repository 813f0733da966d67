"""The twin's conditions: payload schedules, cylinder wear, a perturbed plant, condition files."""

import dataclasses

import numpy as np
import pytest

from appliance.cli.main import main
from appliance.core.errors import ConfigError
from appliance.recording.files import load
from drivers.twin.conditions import (
    UNCERTAINTY,
    parse_schedule,
    payload_segments,
    perturbed_params,
    read_condition,
)
from drivers.twin.source import TwinSettings, plant_params, simulate

SHORT = TwinSettings(duration_s=3.0, seed=5)


def test_the_nominal_crane_is_untouched_by_its_conditions(params):
    base = simulate(SHORT, params)
    same = simulate(dataclasses.replace(SHORT, friction_scale=(1.0, 1.0), perturbation=0.0,
                                        payload_schedule=((0.0, 0.0),)), params)
    for a, b in zip(base, same, strict=True):
        assert a.tobytes() == b.tobytes()
    assert "perturbation" not in SHORT.as_metadata()  # nominal metadata reads as before
    assert dataclasses.replace(SHORT, perturbation=1.0).as_metadata()["perturbation"] == "1.0"


def test_a_payload_step_is_the_constant_payload_from_then_on(params):
    empty = simulate(SHORT, params)[1]
    loaded = simulate(dataclasses.replace(SHORT, payload_kg=300.0), params)[1]
    gripped = simulate(dataclasses.replace(SHORT, payload_schedule=((1.5, 300.0),)), params)[1]
    k = 1500
    assert gripped[:k + 1].tobytes() == empty[:k + 1].tobytes()  # the same until the grip
    assert gripped.tobytes() != empty.tobytes()
    # the lift cylinder's piston side takes most of the new load within a second (the posture,
    # driven open loop by the valves, sags a little under it, so not all)
    after = slice(k + 500, k + 1500)
    empty_p, loaded_p = empty["p1a"][after].mean(), loaded["p1a"][after].mean()
    assert gripped["p1a"][after].mean() - empty_p > 0.5 * (loaded_p - empty_p) > 0
    # a step at the start is the constant payload, bit for bit
    at_start = simulate(dataclasses.replace(SHORT, payload_schedule=((0.0, 300.0),)), params)[1]
    assert at_start.tobytes() == loaded.tobytes()
    assert dataclasses.replace(SHORT, payload_schedule=((1.5, 300.0),)).payload(
        np.array([1.0, 1.5, 2.0])).tolist() == [0.0, 300.0, 300.0]


def test_payload_segments_start_at_the_first_sample_of_a_step():
    t_ns = np.arange(11) * 100_000_000  # 0 .. 1 s in 0.1 s
    assert payload_segments(0.0, (), t_ns) == [(0, 10, 0.0)]
    assert payload_segments(0.0, ((0.25, 100.0), (0.7, 0.0)), t_ns) == [
        (0, 3, 0.0), (3, 7, 100.0), (7, 10, 0.0)]
    assert payload_segments(50.0, ((0.0, 100.0),), t_ns) == [(0, 10, 100.0)]
    assert payload_segments(0.0, ((5.0, 100.0),), t_ns) == [(0, 10, 0.0)]  # after the run


def test_a_worn_cylinder_changes_its_own_motion(params):
    base = simulate(SHORT, params)[1]
    worn = simulate(dataclasses.replace(SHORT, friction_scale=(5.0, 1.0)), params)[1]
    assert not np.array_equal(worn["theta1"], base["theta1"])
    assert np.abs(worn["theta1"] - base["theta1"]).max() < 0.05  # a crane still, not a wreck


def test_a_perturbed_plant_stays_within_the_stated_uncertainty(params):
    a = perturbed_params(params, 1.0, seed=3)
    assert a is not params and perturbed_params(params, 1.0, seed=3) == a  # reproducible
    assert perturbed_params(params, 1.0, seed=4) != a
    assert perturbed_params(params, 0.0, seed=3) is params
    for key, spec in UNCERTAINTY.items():
        if spec[0] == "rel":
            assert abs(a[key] / params[key] - 1) <= 2 * spec[1] + 1e-12, key
        else:
            assert spec[1] <= a[key] <= spec[2], key
    moved = sum(a[k] != params[k] for k in UNCERTAINTY)
    assert moved == len(UNCERTAINTY)
    untouched = set(params.values) - set(UNCERTAINTY)
    assert all(a[k] == params[k] for k in untouched)  # geometry and sensors stay nominal


@pytest.mark.parametrize("text, error", [
    ("8", "must be TIME_S:MASS_KG"), ("8:x", "must be TIME_S:MASS_KG"),
    ("-1:100", "time must be >= 0"), ("1:5000", "not in"), ("1:10,1:20", "same time")])
def test_a_bad_payload_schedule_names_the_step(text, error):
    with pytest.raises(ConfigError, match=error):
        parse_schedule(text)


def test_a_condition_file_is_read_checked_and_overridden_by_flags(tmp_path, capsys):
    f = tmp_path / "log-and-wear.toml"
    f.write_text('[twin]\nseed = 9\nduration_s = 2.0\npayload_schedule = [[1.0, 200.0]]\n'
                 'friction_scale = [2.0, 1.0]\nperturbation = 0.5\n')
    assert read_condition(f)["payload_schedule"] == ((1.0, 200.0),)
    out = tmp_path / "run.mcap"
    assert main(["sim", "--condition", str(f), "--seed", "11", "--out", str(out)]) == 0
    twin = load(out).metadata["twin"]
    assert twin["seed"] == "11" and twin["friction_scale"] == "(2.0, 1.0)"
    assert twin["payload_schedule"] == "((1.0, 200.0),)" and twin["perturbation"] == "0.5"
    capsys.readouterr()
    bad = tmp_path / "bad.toml"
    bad.write_text("[twin]\npayload = 3\n")
    assert main(["sim", "--condition", str(bad), "--out", str(out)]) == 2
    assert "[twin] payload: unknown key" in capsys.readouterr().err
    bad.write_text("[twin]\npayload_schedule = [[1.0, -5.0]]\n")
    assert main(["sim", "--condition", str(bad), "--out", str(out)]) == 2
    assert "-5.0 kg is not in" in capsys.readouterr().err


def test_a_plant_seed_keeps_the_crane_and_draws_other_sensors(params):
    """The same perturbed crane on another day: its plant (the perturbation's draw) from
    plant_seed, its sensors' biases and noise from the seed."""
    day1 = dataclasses.replace(SHORT, perturbation=1.0)
    day2 = dataclasses.replace(day1, seed=SHORT.seed + 1, plant_seed=SHORT.seed)
    assert plant_params(params, day2) == plant_params(params, day1) != params
    s1, t1 = simulate(day1)
    s2, t2 = simulate(day2)
    assert np.array_equal(t1, t2) and not np.array_equal(s1["p1a"], s2["p1a"])
    other = simulate(dataclasses.replace(day1, plant_seed=SHORT.seed + 1))[1]
    assert not np.array_equal(other["theta1"], t1["theta1"])
    assert "plant_seed" not in day1.as_metadata() and day2.as_metadata()["plant_seed"] == "5"
    with pytest.raises(ConfigError, match="'plant_seed' must be an integer >= 0"):
        dataclasses.replace(day1, plant_seed=-1)
