"""The GPU device check's own code, run here on the host build of the library (the same C API
on one CPU thread) with small sizes: every row, fleet and live call is made and reported.
Its figures mean something only on a GPU (`boomstate bench --gpu`)."""

import json
from pathlib import Path

import pytest

from appliance.bench import gpu as bench_gpu
from appliance.recording.files import load
from appliance.recording.json_mcap import write_recording
from observers.cuda import binding
from tests.cuda_host import host_library


@pytest.fixture
def short_recording(tmp_path):
    ref = Path(__file__).resolve().parents[2] / "recordings" / "cycle-40s.mcap"
    rec = load(ref)
    rec.sensors, rec.truth = rec.sensors[:300], rec.truth[:300]
    f = tmp_path / "short.mcap"
    write_recording(f, rec)
    return f


def test_device_check_runs_end_to_end_on_the_host_build(short_recording, monkeypatch):
    monkeypatch.setenv("BOOMSTATE_CUDA_LIB", str(host_library()))
    monkeypatch.setattr(binding, "gpu_available", lambda: True)
    monkeypatch.setattr(bench_gpu, "ROWS", ((256, "block"), (512, "graph")))
    monkeypatch.setattr(bench_gpu, "FLEETS", (3,))
    monkeypatch.setattr(bench_gpu, "LIVE", ((64, 50),))
    monkeypatch.setattr(bench_gpu, "FLEET_STEPS", 80)  # past the 50 warm-up steps
    monkeypatch.setattr(bench_gpu, "GRAPH_PARITY_STEPS", 60)
    monkeypatch.setattr(bench_gpu, "ROW_BUDGET_S", 1e-3)  # every row times a stretch
    monkeypatch.setattr(bench_gpu, "REPLAY_PARTICLES", 64)
    lines = short_recording.parent / "check.jsonl"
    r = bench_gpu.bench_gpu(short_recording, build=False, lines=lines)
    assert r["device"] == "host" and r["steps"] == 300
    # each part written as it was done, in order, as the report has it
    parts = [json.loads(line) for line in lines.read_text().splitlines()]
    assert [p["part"] for p in parts] == ["build_s", "smoke", "parity", "row", "row", "fleet",
                                          "live", "replay", "replay"]
    assert parts[1]["result"]["finite"] and parts[1]["result"]["steps"] == 20
    assert parts[2]["result"]["ok"] and parts[5]["result"] == r["fleets"][0]
    assert r["parity"]["ok"]  # the host build is the numba filter to rounding
    assert max(r["parity"]["max_diff_over_sigma"].values()) < 1e-6
    assert r["parity"]["graph_path_max_diff_over_sigma"] < 1e-6
    assert r["parity"]["flags_equal"] and r["parity"]["resamples_equal"]
    assert [row["particles"] for row in r["rows"]] == [256, 512]
    assert all(0 < row["steps_timed"] <= 300 and row["us_per_step"] > 0 for row in r["rows"])
    assert r["fleets"][0]["filters"] == 3 and r["fleets"][0]["diverged"] == 0
    assert r["live"][0]["calls"] == 50 and r["live"][0]["p99_us"] >= r["live"][0]["p50_us"]
    assert [(v["backend"], v["particles"], v["steps"]) for v in r["replays"]] == [
        ("cuda", 64, 300), ("serial", 64, 300)]
    text = bench_gpu.format_gpu(r)
    assert "Parity with the numba filter" in text and "OK" in text and "fleet" in text
    assert "replay --speed max" in text and "real time: " in text
    assert "first launch: 20 steps" in text and "finite" in text


def test_without_a_gpu_it_says_so(short_recording, monkeypatch):
    monkeypatch.setattr(binding, "gpu_available", lambda: False)
    with pytest.raises(bench_gpu.ObserverError, match="no NVIDIA GPU"):
        bench_gpu.bench_gpu(short_recording, build=False)
