import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from appliance.cli.main import main
from appliance.recording.files import load

REFERENCE = Path(__file__).resolve().parents[1] / "recordings" / "cycle-40s.mcap"


def test_sim_and_info(tmp_path, capsys):
    out = tmp_path / "run.mcap"
    assert main(["sim", "--duration", "2", "--seed", "4", "--out", str(out),
                 "--payload-kg", "100", "--noise-scale", "2", "--dropout", "0.01"]) == 0
    assert "2001 samples" in capsys.readouterr().out
    rec = load(out)
    assert rec.metadata["twin"]["payload_kg"] == "100.0"
    assert rec.metadata["twin"]["noise_scale"] == "2.0"
    assert main(["info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["samples"] == 2001 and info["rate_hz"] == pytest.approx(1000.0)
    assert info["absent"]["s1"] > 0


def test_sim_to_csv_and_convert_back(tmp_path, capsys):
    csv, mcap = tmp_path / "run.csv", tmp_path / "back.mcap"
    assert main(["sim", "--duration", "0.2", "--out", str(csv)]) == 0
    assert main(["convert", str(csv), str(mcap)]) == 0
    assert np.array_equal(load(csv).sensors, load(mcap).sensors)


def test_info_of_the_reference_recording_from_the_shell():
    r = subprocess.run([sys.executable, "-m", "appliance.cli", "info", str(REFERENCE)],
                       capture_output=True, text=True, check=True)
    assert "rate      1000.0 Hz" in r.stdout
    assert "gaps      none" in r.stdout
    assert "samples   40001" in r.stdout


@pytest.mark.parametrize("argv,message", [
    (["info", "nope.mcap"], "nope.mcap: cannot read"),
    (["info", "x.txt"], "unknown recording type"),
    (["sim", "--duration", "1", "--out", "/nonexistent-dir/x.mcap"], "cannot write"),
])
def test_errors_exit_2_without_traceback(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_bad_flag_values_exit_2(capsys):
    with pytest.raises(SystemExit) as e:
        main(["sim", "--duration", "-1", "--out", "x.mcap"])
    assert e.value.code == 2
    assert "must be > 0" in capsys.readouterr().err


def test_bad_params_file_names_it(tmp_path, capsys):
    bad = tmp_path / "crane.toml"
    bad.write_text("[model]\n")
    assert main(["sim", "--duration", "1", "--params", str(bad), "--out",
                 str(tmp_path / "x.mcap")]) == 2
    assert "crane.toml: missing parameter 'model.gravity'" in capsys.readouterr().err


def test_demo_reports_the_run(tmp_path, capsys):
    assert main(["demo", "--report", "--duration", "5", "--dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "theta1 from s1" in out and out.count("RMSE against /truth") == 2
    # the paper's figures only beside the paper's own sensor set (gyro1,s2, not all four)
    assert out.count("paper UKF (gyro1,s2)") == 1
    assert (tmp_path / "demo.mcap").stat().st_size > 0
    assert (tmp_path / "estimate-gyro1-s2.csv").stat().st_size > 0


def test_the_live_demo_plays_the_twin_it_was_given(tmp_path):
    """`boomstate demo --payload-schedule ...` (and every twin flag, a condition file too): the
    twin's process the live demo starts is that twin, to the bit; without flags, the default
    one, played until the UI quits."""
    from appliance.cli.args import twin_flags, twin_settings
    from appliance.cli.demo import twin_command
    from appliance.cli.main import build_parser

    condition = tmp_path / "log.toml"
    condition.write_text("[twin]\nseed = 5\nperturbation = 0.5\n")
    argv = ["demo", "--condition", str(condition), "--payload-schedule", "8:250,30:0",
            "--friction-scale", "3,1.1", "--plant-seed", "9", "--bias-scale", "0.3",
            "--noise-scale", "2", "--dropout", "0.01", "--payload-kg", "40", "--spool-lag"]
    demo = build_parser().parse_args(argv)
    cmd = twin_command(4000, twin_flags(demo), None)
    assert cmd[cmd.index("--duration") + 1] == "1e6" and "--udp" in cmd
    sim = build_parser().parse_args(cmd[cmd.index("sim"):])
    played = dataclasses.replace(twin_settings(sim), duration_s=40.0)  # as `sim --udp` plays
    assert sim.command == "sim" and played == twin_settings(demo)
    assert twin_settings(sim).payload_schedule == ((8.0, 250.0), (30.0, 0.0))
    assert twin_settings(sim).friction_scale == (3.0, 1.1) and twin_settings(sim).seed == 5
    plain = build_parser().parse_args(["demo"])
    assert twin_flags(plain) == []
    assert twin_command(4000, [], 60.0)[-2:] == ["--duration", "60.0"]


def test_a_bad_twin_flag_stops_the_demo_before_it_starts(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[twin]\npayload_schedule = [[8.0, -5.0]]\n")
    assert main(["demo", "--condition", str(bad), "--dir", str(tmp_path)]) == 2
    assert "bad.toml" in capsys.readouterr().err
    assert not (tmp_path / "appliance.log").exists()  # nothing was started


def test_estimate_json_report_and_csv_output(tmp_path, capsys):
    out = tmp_path / "est.csv"
    assert main(["estimate", str(REFERENCE), "--observer", "ukf", "--sensors", "gyro1,s2",
                 "--out", str(out), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    for key in ("observer", "sensors", "steps", "read_s", "calc_s", "write_s", "total_s",
                "realtime_factor", "rmse"):
        assert key in r
    assert r["observer"] == "ukf" and r["steps"] == 40001
    assert set(r["rmse"]) == {"theta1", "omega1", "theta2", "omega2"}
    assert r["rmse"]["theta1"] < 0.2174
    table = load_table(out)
    assert table.shape[0] == 40001
    assert np.isnan(table["innov_s1"]).all() and np.isfinite(table["innov_s2"]).all()


def test_estimate_with_the_particle_filter(tmp_path, capsys):
    src, out = tmp_path / "in.mcap", tmp_path / "est.mcap"
    assert main(["sim", "--duration", "2", "--out", str(src)]) == 0
    capsys.readouterr()
    argv = ["estimate", str(src), "--observer", "pf", "--particles", "300", "--seed", "9",
            "--json"]
    assert main(argv) == 0
    r = json.loads(capsys.readouterr().out)
    assert (r["observer"], r["particles"], r["seed"], r["steps"]) == ("pf", 300, 9, 2001)
    assert r["resamples"] > 0 and r["recoveries"] == 0 and r["rmse"]["theta2"] < 1e-3
    assert main(argv + ["--out", str(out)]) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["rmse"] == r["rmse"]  # the seed makes the run
    with out.open("rb") as fh:
        from mcap.reader import make_reader
        meta = {m.name: m.metadata for m in make_reader(fh).iter_metadata()}
    assert meta["estimate"]["observer"] == "pf" and meta["estimate"]["seed"] == "9"
    assert main(["estimate", str(src), "--observer", "pf", "--particles", "300"]) == 0
    text = capsys.readouterr().out
    assert "pf (300 particles, seed 0" in text and "paper PF" in text


@pytest.mark.parametrize("argv_tail,message", [
    (["--particles", "100"], "particle filter options"),
    (["--observer", "pf", "--particles", "2"], "particle count must be in"),
])
def test_estimate_bad_observer_options_exit_2(capsys, argv_tail, message):
    assert main(["estimate", str(REFERENCE), *argv_tail]) == 2
    assert message in capsys.readouterr().err


def load_table(path):
    import csv
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    names = list(rows[0])
    return np.array([tuple(float(r[n]) if r[n] != "" else np.nan for n in names) for r in rows],
                    dtype=[(n, float) for n in names])


def test_estimate_writes_an_mcap_with_estimates(tmp_path, capsys):
    from mcap.reader import make_reader
    src, out = tmp_path / "in.mcap", tmp_path / "est.mcap"
    assert main(["sim", "--duration", "1", "--out", str(src)]) == 0
    assert main(["estimate", str(src), "--sensors", "all", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "reading from file" in text and "RMSE against /truth" in text
    with out.open("rb") as fh:
        reader = make_reader(fh)
        topics = {c.topic for c in reader.get_summary().channels.values()}
        first = next(reader.iter_messages(topics=["/estimate"]))[2]
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert topics == {"/sensors", "/truth", "/estimate"}
    msg = json.loads(first.data)
    assert {"t_ns", "theta1", "sigma_theta1", "nis", "tip_x_m", "force1_n"} <= set(msg)
    assert meta["estimate"]["sensors"] == "s1,s2,gyro1,gyro2"


@pytest.mark.parametrize("setup,argv_tail,message", [
    ("ref", ["--sensors", "gyro1,s3"], "unknown sensor 's3'"),
    ("empty", [], "no data rows"),
    ("nopressure", [], "no 'p1a' pressure readings"),
])
def test_estimate_bad_input_exits_2(tmp_path, capsys, setup, argv_tail, message):
    if setup == "ref":
        path = REFERENCE
    else:
        path = tmp_path / "rig.csv"
        header = "t_ns,seq,s1,s2,gyro1,gyro2,p1a,p1b,p2a,p2b"
        rows = [] if setup == "empty" else ["0,0,1.0,1.5,0,0,,3e6,3e6,5e6",
                                              "1000000,1,1.0,1.5,0,0,,3e6,3e6,5e6"]
        path.write_text("\n".join([header, *rows]) + "\n")
    assert main(["estimate", str(path), *argv_tail]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err



def test_warm_reports_each_task_and_leaves_the_kernels_in_the_cache(capsys):
    """`boomstate warm` (here on the cache `make test` warmed, so in seconds): every task
    says it is ready, and the cache holds the filters' whole-run kernels."""
    from appliance.core.jit import CACHE_DIR

    assert main(["warm", "--jobs", "2"]) == 0
    out = capsys.readouterr().out
    for task in ("pf", "ukf", "rest"):
        assert f"  {task} " in out
    assert out.count("kernels ready in") == 3 and "kernel cache warm in" in out
    cached = {p.name.split(".")[1].split("-")[0] for p in Path(CACHE_DIR).rglob("*.nbi")}
    assert {"pf_run", "ukf_run"} <= cached, cached
