"""The benchmark's particle filter rows: keys, consistency, and the table in N."""

from pathlib import Path

from appliance.bench.pf import bench_pf, format_pf
from appliance.core.channels import parse_sensor_set
from appliance.recording.json_mcap import read_recording
from observers.estimate import prepare

REFERENCE = Path(__file__).resolve().parents[2] / "recordings" / "cycle-40s.mcap"


def test_pf_rows_report_both_backends_and_the_scaling_table():
    rec = read_recording(REFERENCE)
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
