"""`boomstate fleet estimate` on a dask LocalCluster of worker processes: every recording's
estimate file is the one serial `estimate` writes, byte for byte; a broken recording is a row
with its error; a second run skips what is done and redoes what changed."""

import csv
import math
import os

import pytest

from appliance.cli.main import main
from appliance.fleet.estimate import fleet_estimate, output_stem
from appliance.offline import run_estimate
from appliance.recording.json_mcap import write_recording
from appliance.recording.simulation import simulated_recording
from drivers.twin.source import TwinSettings


@pytest.fixture(scope="module")
def fleet(tmp_path_factory, params):
    d = tmp_path_factory.mktemp("fleet")
    paths = []
    for seed, payload in ((21, 0.0), (22, 120.0), (23, 300.0)):
        f = d / f"crane-{seed}.mcap"
        write_recording(f, simulated_recording(
            TwinSettings(duration_s=2.0, seed=seed, payload_kg=payload), params))
        paths.append(f)
    broken = d / "broken.mcap"
    broken.write_bytes(b"\x89MCAP0\r\n not a recording")
    return d, [*paths, broken]


def test_a_fleet_gives_what_serial_estimate_gives_and_names_the_broken(fleet, tmp_path):
    d, paths = fleet
    out = tmp_path / "out"
    r = fleet_estimate(paths, out, workers=2)
    assert r["workers"] == 2 and (r["done"], r["skipped"], r["failed"]) == (3, 0, 1)
    rows = r["rows"]
    assert [x["recording"] for x in rows] == [str(p) for p in paths]  # in the given order
    assert "broken.mcap" in rows[3]["error"]
    for p, row in zip(paths[:3], rows[:3], strict=True):
        serial = tmp_path / f"{p.stem}.csv"
        run_estimate(p, "gyro1,s2", serial)
        assert (out / row["estimate"]).read_bytes() == serial.read_bytes()
        assert row["samples"] == 2001 and row["gaps"] == 0 and row["rmse"]["theta2"] < 1e-3
        assert row["travel_1_m"] > 0 and row["load_cycles_1"] >= 0
    with (out / "fleet.csv").open() as fh:
        table = list(csv.DictReader(fh))
    assert len(table) == 4 and table[3]["error"] and float(table[0]["rmse_theta2"]) < 1e-3


def test_a_second_run_skips_what_is_done_and_redoes_what_changed(fleet, tmp_path):
    d, paths = fleet
    out = tmp_path / "out"
    fleet_estimate(paths[:3], out, workers=1)
    first = (out / f"{output_stem(paths[1])}.csv").stat().st_mtime_ns
    st = paths[1].stat()
    os.utime(paths[1], ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # the file changed
    r = fleet_estimate(paths[:3], out, workers=1)
    assert (r["done"], r["skipped"], r["failed"]) == (1, 2, 0)
    assert [x["skipped"] for x in r["rows"]] == [True, False, True]
    assert (out / f"{output_stem(paths[1])}.csv").stat().st_mtime_ns > first
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporaries left


def test_a_task_run_again_in_the_same_run_counts_its_own_row_as_done(fleet, tmp_path):
    """A worker that wrote a recording's row and was lost before it reported it: the
    scheduler runs the task again, which finds that row. Of this run: done, not skipped (the
    fleet's count would miss it); of an earlier run: skipped."""
    from appliance.fleet.estimate import estimate_one

    _, paths = fleet
    out = tmp_path / "out"
    out.mkdir()
    first = estimate_one(str(paths[0]), str(out), run_id="run-a")
    again = estimate_one(str(paths[0]), str(out), run_id="run-a")
    later = estimate_one(str(paths[0]), str(out), run_id="run-b")
    assert not first["skipped"] and not again["skipped"] and later["skipped"]
    assert again["estimate"] == first["estimate"] and again["run"] == "run-a"


def test_the_command_reports_the_fleet_and_fails_on_a_broken_recording(fleet, tmp_path, capsys):
    d, _ = fleet
    rc = main(["fleet", "estimate", str(d / "*.mcap"), "--out", str(tmp_path / "o"),
               "--workers", "2"])
    text = capsys.readouterr().out
    assert rc == 1 and "3 estimated, 0 already done, 1 failed" in text
    assert "FAILED" in text and "broken.mcap" in text and "fleet.csv" in text


def test_the_study_says_how_well_each_removed_sensor_is_replaced(fleet, tmp_path, capsys):
    """`fleet study`: every recording with every set of one channel removed; each virtual
    sensor's error against the truth as a direct estimate of that set gives it; the report,
    the table and the plot; the broken recording named."""
    import numpy as np

    from appliance.core.channels import STATE_NAMES, parse_sensor_set
    from appliance.fleet.study import default_sets, fleet_study, virtual_states
    from appliance.recording.files import load
    from observers.estimate import estimate
    from observers.factory import make_observer

    d, paths = fleet
    out = tmp_path / "study"
    r = fleet_study(paths, out, workers=2)
    assert default_sets() == ("s2,gyro1,gyro2", "s1,gyro1,gyro2", "s1,s2,gyro2", "s1,s2,gyro1")
    good = [x for x in r["rows"] if "error" not in x]
    assert len(good) == 3 * 4 and len(r["failed"]) == 1
    assert "broken.mcap" in r["failed"][0]["recording"]
    row = next(x for x in good if x["crane"] == "crane-22" and x["removed"] == "s1")
    rec = load(paths[1])
    run = estimate(make_observer("ukf"), rec.sensors, parse_sensor_set("s2,gyro1,gyro2"))
    e = run.x[:, 0] - rec.truth["theta1"]
    assert row["rmse_theta1"] == float(np.sqrt(np.mean(e ** 2)))
    assert row["against"] == "truth" and 0.0 <= row["nees_coverage"] <= 1.0
    assert abs(row["payload_kg"] - 120.0) < 30.0  # the full-sensor estimate's payload
    assert virtual_states("s1,s2,gyro2") == ("omega1", "omega2")
    s = {x["removed"]: x for x in r["summary"]}
    assert s["gyro1"]["recordings"] == 3 and math.isfinite(s["gyro1"]["median_omega2"])
    assert s["s2"]["median_theta2"] <= s["s2"]["p95_theta2"]
    text = (out / "study.txt").read_text()
    for gone, st in (("s1", "theta1"), ("s2", "theta2"), ("gyro1", "omega1"), ("gyro2", "omega2")):
        assert any(line.split()[1:3] == [gone, st] for line in text.splitlines()[2:]), text
    assert (out / "study.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with (out / "study.csv").open() as fh:
        assert len(list(csv.DictReader(fh))) == 13
    assert STATE_NAMES[0] == "theta1"
    assert main(["fleet", "study", str(d / "crane-2*.mcap"), "--out", str(tmp_path / "cli"),
                 "--sets", "s2,gyro1,gyro2", "--workers", "1"]) == 0
    printed = capsys.readouterr().out
    assert "boomstate fleet study: 3 recordings" in printed and "theta1" in printed
