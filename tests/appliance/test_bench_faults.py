"""`boomstate bench --soak` and `--faults` against a real appliance process: short runs whose
checks must hold, and the hostile recordings every reader must refuse or read whole."""

import pytest

from appliance.bench.faults import ROWS, bench_faults, format_faults
from appliance.bench.hostile import hostile_copies
from appliance.bench.soak import bench_soak, format_soak
from appliance.core.errors import RecordingError
from appliance.recording.files import open_recording
from appliance.recording.reference import reference_recording


def test_a_short_soak_holds_every_check():
    """20 s of the twin over a lossy, reordering, duplicating link with a fuzzing client:
    alive to the end, every sample that arrived estimated and recorded, the status always
    answered, no descriptor left open."""
    r = bench_soak(20.0, fuzz_hz=40.0)
    text = format_soak(r)
    assert r["ok"], text
    assert r["lost_on_link"] > 0 and r["duplicated_on_link"] > 0 and r["reordered_on_link"] > 0
    assert r["estimated"] == r["delivered_samples"] == r["recorded_estimates"]
    assert r["fuzz_frames"] > 400 and r["status_answers"] > 20
    assert "ok   every sample that arrived in its window estimated" in text


def test_the_fault_rows_against_a_live_appliance():
    """Forged sequence numbers and unsigned datagrams where a key is required lose no sample
    and leave none unestimated (a forged number before the twin's first one used to set the
    numbering, and every real sample after it was late); 1,100 control connections leave an
    earlier client served and no descriptor behind."""
    names = ["forged sequence numbers", "unsigned datagrams, key required",
             "1,100 control connections"]
    r = bench_faults(names)
    assert set(r["rows"]) == set(names) and set(names) <= set(ROWS)
    assert r["ok"], format_faults(r)
    for row in r["rows"].values():
        assert row["survived"] and row["lost"] == row["not_estimated"] == 0


@pytest.mark.parametrize("name", ["huge-chunk-claims.mcap", "cut-off.mcap", "flipped-bytes.mcap",
                                  "garbage.mcap", "zstd-bomb.mcap", "empty.mcap"])
def test_a_hostile_recording_is_refused_or_read_whole_by_both_decoders(tmp_path, name):
    f = {p.name: p for p in hostile_copies(reference_recording(), tmp_path)}[name]
    for decoder in ("auto", "mcap"):
        try:
            rec = open_recording(f, decoder)
            rows = rec.samples().sensors.shape[0]
        except RecordingError as e:
            assert name in str(e)  # the error names the file
            continue
        assert name == "cut-off.mcap" and rec.truncated and 0 < rows < 40001, (name, rows)


def test_a_row_that_raises_is_a_failed_row_and_leaves_no_appliance_running(monkeypatch):
    from appliance.bench import faults
    from appliance.bench.fault_harness import LiveAppliance

    started = []

    def broken(tmp):
        started.append(LiveAppliance(tmp))
        raise ValueError("a fault of the row itself")

    monkeypatch.setitem(faults.ROWS, "broken", broken)
    r = bench_faults(["broken"])
    assert not r["ok"] and "did not run: ValueError" in r["rows"]["broken"]["detail"]
    assert started and started[0].proc.poll() is not None
