"""The benchmark: the particle filter rows (keys, consistency, the table in N) and the UKF's
against filterpy, with and without filterpy installed."""

import sys
from pathlib import Path

import pytest

from appliance.bench.pf import bench_pf, format_pf
from appliance.bench.ukf import bench_ukf, format_bench
from appliance.core.channels import parse_sensor_set
from appliance.recording.files import load
from appliance.recording.json_mcap import write_recording
from appliance.recording.simulation import simulated_recording
from drivers.twin.source import TwinSettings
from observers.estimate import prepare

REFERENCE = Path(__file__).resolve().parents[2] / "recordings" / "cycle-40s.mcap"


def test_pf_rows_report_both_backends_and_the_scaling_table():
    rec = load(REFERENCE)
    arrays = tuple(a[:400] for a in prepare(rec.sensors, parse_sensor_set("gyro1,s2")))
    r = bench_pf(arrays, rec.truth[:400], repeats=1, scaling=((200, 100), (3000, 20)))
    assert r["pf_backend"] in ("serial", "parallel")
    assert r["pf_us_per_step"] == r["pf_stats"][r["pf_backend"]]["median"] > 0
    assert r["pf_live_us_per_step"] > 0 and set(r["pf_rmse"]) >= {"theta1", "theta2"}
    assert [t["particles"] for t in r["pf_scaling"]] == [200, 3000]
    for t in r["pf_scaling"]:
        assert t["us_per_step"] == min(t["serial"]["median"], t["parallel"]["median"])
        assert t["ns_per_particle_step"] == t["us_per_step"] / t["particles"] * 1e3
    text = "\n".join(format_pf(r))
    assert "N = 1024" in text and "3,000" in text


@pytest.fixture(scope="module")
def two_seconds(tmp_path_factory, params):
    f = tmp_path_factory.mktemp("bench") / "two.mcap"
    write_recording(f, simulated_recording(TwinSettings(duration_s=2.0, seed=4), params))
    return f


def test_the_ukf_rows_compare_with_filterpy_where_it_is_installed(two_seconds):
    r = bench_ukf(two_seconds, repeats=1, filterpy_steps=200, pf=False)
    assert r["steps"] >= 1990 and r["filterpy_steps_timed"] == 200
    assert r["speedup_vs_filterpy"] == r["filterpy_us_per_step"] / r["ukf_us_per_step"] > 1
    assert r["machine"]["filterpy"] and "speed-up over filterpy" in format_bench(r)
    # both of the reader's decoders timed on the same file
    assert set(r["read_s_by_decoder"]) == {"fast", "mcap"}
    assert all(t > 0 for t in r["read_s_by_decoder"].values())
    assert "fast decoder" in format_bench(r) and "mcap's reader" in format_bench(r)


def test_the_bench_runs_without_filterpy_and_says_so(two_seconds, monkeypatch):
    """filterpy is a dev extra: an installed appliance benchmarks without it."""
    monkeypatch.setitem(sys.modules, "filterpy", None)  # import raises ImportError
    monkeypatch.setitem(sys.modules, "filterpy.kalman", None)
    r = bench_ukf(two_seconds, repeats=1, filterpy_steps=200, pf=False)
    assert r["filterpy_stats"] is None and r["speedup_vs_filterpy"] is None
    assert r["machine"]["filterpy"] is None and r["ukf_us_per_step"] > 0
    text = format_bench(r)
    assert "filterpy UKF" in text and "not installed" in text and "speed-up" not in text


def test_the_live_bench_measures_the_screen_attached():
    """`bench --live --tui`: the appliance fed at 1 kHz with the real screen attached in its
    own process; every sample estimated, and the screen's CPU and redraws reported."""
    from appliance.bench.live import bench_live_udp, format_live

    r = bench_live_udp(3.0, tui=True)
    assert r["path"] == "udp+tui" and r["estimated"] == r["arrived"] > 2500
    assert r["tui_redraw_hz"] > 1.0 and r["tui_cpu_percent_of_one_core"] > 0.0
    assert "the screen (120x40) redrew at" in format_live(r)
