"""The evaluation suite's figures: chi-square quantiles against scipy, NEES and its coverage on
draws whose answer is known, settling times on made-up error traces, and the command."""

import json
import math
import re

import numpy as np
import pytest
from scipy import stats

from appliance.cli.main import main
from appliance.core.chi2 import chi2_ppf, gamma_p
from appliance.evaluate.metrics import (
    coverage,
    nees,
    payload_figures,
    settle_times,
    tails,
    tails_by_phase,
)
from appliance.evaluate.suite import SENSOR_SETS, suite


@pytest.mark.parametrize("dof", [1, 2, 3, 4, 7, 12])
@pytest.mark.parametrize("q", [0.001, 0.025, 0.5, 0.975, 0.999])
def test_chi2_quantiles_equal_scipys(dof, q):
    assert chi2_ppf(q, dof) == pytest.approx(stats.chi2.ppf(q, dof), rel=1e-9)
    x = stats.chi2.ppf(q, dof)
    assert gamma_p(dof / 2, x / 2) == pytest.approx(q, rel=1e-10)


def test_nees_is_the_mahalanobis_distance():
    P = np.array([[4.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0.25, 0], [0, 0, 0, 9]])[None]
    e = np.array([[2.0, 1.0, 0.5, 3.0]])
    assert nees(e, P, np.zeros((1, 4)))[0] == pytest.approx(4.0)
    bad = np.full((1, 4, 4), np.nan)
    assert np.isnan(nees(e, bad, np.zeros((1, 4)))[0])


def test_an_honest_sigma_covers_95_percent_and_a_lying_one_none():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(4, 4))
    P = A @ A.T + 0.1 * np.eye(4)
    e = rng.multivariate_normal(np.zeros(4), P, size=20000)
    Ps = np.broadcast_to(P, (len(e), 4, 4))
    honest = coverage(nees(e, Ps, np.zeros_like(e)), 4)
    assert 0.94 < honest < 0.96
    assert coverage(nees(e, Ps / 100, np.zeros_like(e)), 4) < 0.01  # sigma 10x too small


def test_the_tails_tell_a_cautious_sigma_from_a_confident_one():
    rng = np.random.default_rng(1)
    e = rng.normal(size=(20000, 4))
    Ps = np.broadcast_to(np.eye(4), (len(e), 4, 4))
    lo, inside, hi = tails(nees(e, Ps, np.zeros_like(e)), 4)
    assert 0.02 < lo < 0.03 and 0.94 < inside < 0.96 and 0.02 < hi < 0.03
    lo, inside, hi = tails(nees(e, Ps * 100, np.zeros_like(e)), 4)  # sigma 10x too large
    assert lo > 0.99 and hi == 0.0
    lo, inside, hi = tails(nees(e, Ps / 100, np.zeros_like(e)), 4)  # 10x too small
    assert hi > 0.99 and lo == 0.0
    lo, inside, hi = tails(np.array([np.nan, 4.0]), 4)  # no covariance counts as confident
    assert (lo, inside, hi) == (0.0, 0.5, 0.5)


def test_the_steps_outside_the_band_are_told_by_where_they_lie():
    """40 s at 1 kHz with changes at 8 and 30 s: the NEES inside the band but too confident for
    the first second, too cautious for the second after the grip, too confident for a second at
    20 s (running) and without a covariance for 10 ms at 35 s."""
    t = np.arange(0, 40, 0.001)
    v = np.full(len(t), 4.0)  # inside the 4-dof band (0.48 to 11.1)
    v[t < 1.0] = 50.0
    v[(t >= 8.0) & (t < 9.0)] = 0.1
    v[(t >= 20.0) & (t < 21.0)] = 30.0
    v[(t >= 35.0) & (t < 35.01)] = np.nan
    ph = tails_by_phase(t, v, 4, [8.0, 30.0])
    assert ph["start"] == pytest.approx({"steps": 3 / 40, "below": 0.0, "above": 1 / 40})
    assert ph["after_change"] == pytest.approx({"steps": 6 / 40, "below": 1 / 40, "above": 0.0})
    assert ph["running"] == pytest.approx({"steps": 31 / 40, "below": 0.0,
                                           "above": 1 / 40 + 0.01 / 40})
    lo, _, hi = tails(v, 4)  # the phases add up to the whole run's tails
    assert sum(p["below"] for p in ph.values()) == pytest.approx(lo)
    assert sum(p["above"] for p in ph.values()) == pytest.approx(hi)
    # a change within the start counts as the start; the steps after it there as running
    early = tails_by_phase(t, v, 4, [1.0])
    assert early["start"]["steps"] == pytest.approx(3 / 40)
    assert early["after_change"]["steps"] == pytest.approx(1 / 40)
    assert early["after_change"]["below"] == 0.0
    assert early["running"]["below"] == pytest.approx(1 / 40)


def test_settling_is_the_time_back_to_the_pre_step_error():
    t = np.arange(0, 10, 0.001)
    err = np.full((len(t), 4), 1e-4)
    err[(t >= 5.0) & (t < 6.5), 0] = 0.05  # theta1 off for 1.5 s after a step at 5 s
    assert settle_times(t, err, [5.0])[0] == pytest.approx(1.5, abs=2e-3)
    err[t >= 5.0, 0] = 0.05  # never back
    assert math.isnan(settle_times(t, err, [5.0])[0])
    assert math.isnan(settle_times(t, err, [9.5])[0])  # too close to the end to tell


def test_the_payload_is_judged_from_3_s_after_the_start_and_each_change():
    """A log of 250 kg gripped at 8 s and let go at 30 s; the estimate takes 2 s to follow
    each change, then is 5 kg off with a sigma of 5 kg (inside 1.96 sigma) until 20 s, where
    it is 30 kg off with the same sigma (outside) until the log is let go."""
    t = np.arange(0, 40, 0.001)
    true_kg = np.where((t >= 8.0) & (t < 30.0), 250.0, 0.0)
    est = true_kg + 5.0
    est[(t >= 20.0) & (t < 30.0)] += 25.0
    for change in (8.0, 30.0):
        late = (t >= change) & (t < change + 2.0)
        est[late] = true_kg[np.searchsorted(t, change) - 1] + 5.0  # still the old value
    f = payload_figures(t, est, np.full_like(t, 5.0), true_kg, [8.0, 30.0])
    assert f["after_change_kg"] == pytest.approx([5.0, 30.0, 5.0])
    late_s, off_s = 4.0, 10.0  # 2 s after each change, and 20-30 s
    assert f["coverage"] == pytest.approx(1.0 - (late_s + off_s) / 40.0, abs=1e-4)
    err = est - true_kg
    assert f["rmse_kg"] == pytest.approx(np.sqrt(np.mean(err ** 2)))
    # a change too close to the end leaves nothing to judge after it
    end = payload_figures(t, est, np.ones_like(t), true_kg, [38.0])
    assert math.isnan(end["after_change_kg"][1])
    # a collapsed sigma (0) covers no step, and says so without a warning
    assert payload_figures(t, est, np.zeros_like(t), true_kg, [8.0, 30.0])["coverage"] == 0.0


def test_the_payload_after_the_start_and_after_a_change_are_told_apart():
    """The payload target is about a log gripped or let go: the summary gives those stretches
    apart from the start's (where the filter finds the load it started with), and all of
    them together as before; a stretch too short to judge (NaN) counts in none."""
    from appliance.evaluate.runner import _payload_summary, payload_table

    runs = [{"rmse_kg": 6.0, "coverage": 1.0, "after_change_kg": [12.0, 5.0, 8.0]},
            {"rmse_kg": 4.0, "coverage": 0.9, "after_change_kg": [4.0]},
            {"rmse_kg": 9.0, "coverage": 0.8, "after_change_kg": [20.0, math.nan]}]
    q = _payload_summary(runs)
    assert q["after_start"] == {"median_kg": 12.0, "max_kg": 20.0,
                                "within_tolerance": pytest.approx(1 / 3), "stretches": 3}
    assert q["after_step"] == {"median_kg": 6.5, "max_kg": 8.0, "within_tolerance": 1.0,
                               "stretches": 2}
    assert (q["after_change_kg"], q["after_change_max_kg"]) == (8.0, 20.0)
    assert q["within_tolerance"] == pytest.approx(3 / 5)
    # no change in any run: nothing to judge after one, said as such
    none = _payload_summary([{"rmse_kg": 1.0, "coverage": 1.0, "after_change_kg": [3.0]}])
    assert none["after_step"]["stretches"] == 0 and math.isnan(none["after_step"]["max_kg"])
    lines = payload_table([{"observer": "ukf", "sensors": "all", "payload": q}])
    row = lines[-1].split()
    assert row[:3] == ["ukf", "all", "6.0"]
    assert row[3:9] == ["12.0", "20.0", "0.33", "6.5", "8.0", "1.00"]
    assert "after the start" in lines[3] and "after a change" in lines[3]


def test_the_suite_is_fixed_and_has_36_cranes():
    runs = suite()
    assert len(runs) == 36 and len({r.name for r in runs}) == 36
    assert [r.name for r in runs] == [r.name for r in suite()]
    assert sum(bool(r.payload_steps) for r in runs) == 24
    # a third of the cranes start holding a log: no step at 0 s to settle from
    held = [r for r in runs if r.settings.payload(np.zeros(1))[0] > 0]
    assert len(held) == 12 and all(r.payload_steps == [20.0] for r in held)
    assert {r.settings.perturbation for r in runs} == {0.0, 1.0}
    assert len(SENSOR_SETS) >= 5


def test_evaluate_prints_the_table_and_writes_every_run(tmp_path, capsys):
    out = tmp_path / "ev.json"
    assert main(["evaluate", "--observers", "ukf", "--seeds", "1", "--duration", "3",
                 "--sensors", "all;gyro1,s2", "--workers", "1", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "12 runs (seed 101 x 3 payloads x 2 wear x 2 plants), 3 s each" in text
    assert "ukf  all" in text and "ukf  gyro1,s2" in text and "the paper" in text
    doc = json.loads(out.read_text())
    assert len(doc["runs"]) == 24 and len(doc["summary"]) == 2
    row = doc["runs"][0]
    assert set(row["rmse"]) == {"theta1", "omega1", "theta2", "omega2"}
    assert 0 <= row["nees_coverage"] <= 1 and row["divergences"] == 0
    all_set = next(s for s in doc["summary"] if s["sensors"] == "all")
    assert all_set["rmse"]["theta1"] < 0.01  # with s1, theta1 is measured
    # the augmented UKF estimates the payload: its figures against the twin's truth
    assert all_set["payload"]["runs"] == 12 and row["payload"]["rmse_kg"] >= 0.0
    assert len(row["payload"]["after_change_kg"]) == 1  # 3 s only: the start, no change
    assert "the payload, kg" in text
    # where the steps outside the band lie: per run, and their means adding up per set
    assert "where the steps outside the NEES band lie" in text
    assert set(row["nees_by_phase"]) == {"start", "after_change", "running"}
    mine = [r for r in doc["runs"] if r["sensors"] == "all"]
    assert sum(p["above"] for p in all_set["nees_by_phase"].values()) == pytest.approx(
        np.mean([r["nees_above"] for r in mine]))
    assert main(["evaluate", "--observers", "kalman"]) == 2
    assert main(["evaluate", "--sensors", "gyro9"]) == 2


def test_the_suite_on_the_fleet_engine_gives_what_one_process_gives():
    """`evaluate --workers 2` runs on a dask LocalCluster (the fleet's engine): the same rows,
    in the suite's order, as in this process, to the bit."""
    from appliance.evaluate.runner import evaluate_suite
    from appliance.evaluate.suite import suite

    runs = suite((101,), 2.0)[:4]
    here = evaluate_suite(runs, ("ukf",), ("all", "gyro1,s2"), workers=1)
    dask = evaluate_suite(runs, ("ukf",), ("all", "gyro1,s2"), workers=2)

    def figures(rows):
        return [{k: v for k, v in r.items() if k != "calc_s"} for r in rows]

    assert json.dumps(figures(dask)) == json.dumps(figures(here))
    assert [r["run"] for r in dask][::2] == [r.name for r in runs]


def test_the_seeds_are_a_count_or_a_list_of_other_cranes():
    """--seeds N: the suite's first N seeds (101 on); --seeds A,B: those seeds' cranes, the
    same conditions on other draws; a bad list names the problem."""
    import argparse

    from appliance.cli.evaluate import suite_seeds

    assert suite_seeds("3") == (101, 102, 103) and suite_seeds("1") == (101,)
    assert suite_seeds("5") == (101, 102, 103, 104, 105)
    assert suite_seeds("201,202, 203") == (201, 202, 203)
    runs = suite(suite_seeds("201,202"), 3.0)
    assert len(runs) == 24 and {r.settings.seed for r in runs} == {201, 202}
    assert runs[0].name.startswith("seed 201, ")
    for bad, why in [("0", "at least one"), ("201,201", "twice"), ("201,x", "whole number"),
                     ("-1,2", "[0, 2^64)")]:
        with pytest.raises(argparse.ArgumentTypeError, match=re.escape(why)):
            suite_seeds(bad)


def test_evaluate_judges_another_tuning_file(tmp_path, capsys):
    """--tuning FILE: the observers run with that file's tuning (read once, sent with the
    tasks); a UKF told its cylinder sensors are ten times noisier tracks worse on the same
    cranes. A file the observers cannot load is refused before any run, naming the key."""
    from importlib import resources

    shipped = resources.files("observers").joinpath("observers.toml").read_text()
    noisy = tmp_path / "noisy.toml"
    head, tail = shipped.split("[ukf.measurement_noise]", 1)
    noisy.write_text(head + "[ukf.measurement_noise]" + tail.replace(
        "sigma_s1_m = 1.0e-4", "sigma_s1_m = 1.0e-3", 1))
    figures = {}
    for name, extra in (("shipped", []), ("noisy", ["--tuning", str(noisy)])):
        out = tmp_path / f"{name}.json"
        assert main(["evaluate", "--observers", "ukf", "--seeds", "1", "--duration", "3",
                     "--sensors", "all", "--workers", "1", "--json", str(out), *extra]) == 0
        doc = json.loads(out.read_text())
        figures[name] = [r["rmse"]["theta1"] for r in doc["runs"]]
        assert doc["suite"]["tuning"] == (str(noisy) if extra else None)
    assert f"tuning {noisy}" in capsys.readouterr().out
    assert np.median(figures["noisy"]) > 1.5 * np.median(figures["shipped"])
    broken = tmp_path / "broken.toml"
    broken.write_text(shipped.replace("[pf.augment.start]", "[pf.augment.begin]"))
    assert main(["evaluate", "--observers", "pf", "--seeds", "1", "--duration", "3",
                 "--workers", "1", "--tuning", str(broken)]) == 2
    err = capsys.readouterr().err
    assert str(broken) in err and "[pf.augment.start]" in err
