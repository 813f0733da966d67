from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from appliance.core.errors import RecordingError
from appliance.recording import reference
from appliance.recording.files import load, open_recording, save
from appliance.recording.json_mcap import Recording, write_recording
from appliance.recording.simulation import simulated_recording
from appliance.recording.summary import summarise
from drivers.twin.source import TwinSettings

FIXTURES_OK = [HealthCheck.function_scoped_fixture]
REFERENCE = Path(__file__).resolve().parents[2] / "recordings" / "cycle-40s.mcap"


@pytest.fixture(scope="module")
def short(params):
    return simulated_recording(TwinSettings(duration_s=0.5, seed=5, dropout=0.05), params)


def test_sim_to_mcap_to_arrays_is_exact(tmp_path, short):
    f = tmp_path / "r.mcap"
    write_recording(f, short)
    back = load(f)
    assert back.sensors.dtype == short.sensors.dtype
    assert back.sensors.tobytes() == short.sensors.tobytes()  # NaN (absent) included
    assert back.truth.tobytes() == short.truth.tobytes()
    assert back.metadata["twin"]["seed"] == "5"
    assert back.metadata["boomstate"]["version"]
    assert float(back.metadata["crane_params"]["bodies.jib_mass"]) == 157.87


def test_mcap_is_zstd_chunked_with_json_schemas(tmp_path, short):
    f = tmp_path / "r.mcap"
    write_recording(f, short)
    with f.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
    assert {s.encoding for s in summary.schemas.values()} == {"jsonschema"}
    assert {c.topic: c.message_encoding for c in summary.channels.values()} == {
        "/sensors": "json", "/truth": "json"}
    assert summary.statistics.message_count == 2 * short.sensors.shape[0]


def test_same_recording_same_bytes(tmp_path, short):
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    write_recording(a, short)
    write_recording(b, short)
    assert a.read_bytes() == b.read_bytes()


def test_csv_round_trip(tmp_path, short):
    f = tmp_path / "r.csv"
    save(f, short)
    back = load(f)
    assert back.sensors.tobytes() == short.sensors.tobytes()
    assert back.truth.tobytes() == short.truth.tobytes()


def test_csv_without_truth_and_with_extra_columns(tmp_path, short):
    f = tmp_path / "rig.csv"
    save(f, Recording(sensors=short.sensors))
    lines = f.read_text().splitlines()
    # a rig's own column order with an extra column
    head = lines[0].split(",")
    order = list(reversed(range(len(head))))
    rows = [",".join([line.split(",")[i] for i in order] + ["x"]) for line in lines]
    rows[0] = rows[0][:-1] + "operator"
    f.write_text("\n".join(rows) + "\n")
    back = load(f)
    assert back.truth is None
    assert back.sensors.tobytes() == short.sensors.tobytes()


HEADER = "t_ns,seq,s1,s2,gyro1,gyro2,p1a,p1b,p2a,p2b"
ROW = "{t},{k},1.0,1.5,0.0,0.0,5e6,3e6,3e6,5e6"


def csv_file(tmp_path, rows, header=HEADER):
    f = tmp_path / "bad.csv"
    f.write_text("\n".join([header, *rows]) + "\n")
    return f


@pytest.mark.parametrize("header,rows,message", [
    ("t_ns,seq,s1,s2,gyro1,p1a,p1b,p2a,p2b", ["0,0,1,1,0,1,1,1,1"], r"missing column\(s\) gyro2"),
    (HEADER, [ROW.format(t=0, k=0), "1000000,1,1.0,abc,0,0,5e6,3e6,3e6,5e6"],
     r"row 3 column 's2': not a number: 'abc'"),
    (HEADER, [ROW.format(t=0, k=0), "1000000,1,1.0,1.5,nan,0,5e6,3e6,3e6,5e6"],
     r"row 3 column 'gyro1': 'nan' is not a finite number"),
    (HEADER, [ROW.format(t=0, k=0), ROW.format(t=2000000, k=1), ROW.format(t=1000000, k=2)],
     r"row 4 column 't_ns': time does not increase"),
    (HEADER, [ROW.format(t=0, k=0), ROW.format(t=0, k=1)], r"row 3 column 't_ns'"),
    (HEADER, ["0.5,0,1,1,0,0,1,1,1,1"], r"row 2 column 't_ns': needs a 64-bit integer"),
    (HEADER, ["0,0,1,1"], r"row 2 has 4 cells"),
    (HEADER, [], r"no data rows"),
])
def test_bad_csv_names_row_and_column(tmp_path, header, rows, message):
    with pytest.raises(RecordingError, match=message):
        load(csv_file(tmp_path, rows, header))


def test_empty_cells_are_absent_channels(tmp_path):
    f = csv_file(tmp_path, [ROW.format(t=0, k=0), "1000000,1,,1.5,0,0,5e6,3e6,3e6,5e6"])
    s = load(f).sensors
    assert np.isnan(s["s1"][1]) and s["s1"][0] == 1.0


def test_empty_csv_and_unknown_extension(tmp_path):
    (tmp_path / "e.csv").write_text("")
    with pytest.raises(RecordingError, match="empty file"):
        load(tmp_path / "e.csv")
    with pytest.raises(RecordingError, match="unknown recording type '.txt'"):
        load(tmp_path / "x.txt")


def test_not_an_mcap_file(tmp_path):
    f = tmp_path / "x.mcap"
    f.write_bytes(b"hello, this is not mcap")
    with pytest.raises(RecordingError, match="x.mcap"):
        load(f)
    with pytest.raises(RecordingError, match="cannot read"):
        load(tmp_path / "missing.mcap")


@settings(max_examples=60, deadline=None, suppress_health_check=FIXTURES_OK)
@given(text=st.text(alphabet=st.sampled_from("0123456789.,-e\nnax "), max_size=300))
def test_csv_decoder_fuzz(tmp_path, text):
    f = tmp_path / "fuzz.csv"
    f.write_text(HEADER + "\n" + text)
    try:
        rec = load(f)
    except RecordingError:
        return
    assert np.all(np.diff(rec.sensors["t_ns"]) > 0)


@pytest.fixture(scope="module")
def small_mcap_bytes(tmp_path_factory, params):
    f = tmp_path_factory.mktemp("m") / "s.mcap"
    write_recording(f, simulated_recording(TwinSettings(duration_s=0.05), params))
    return f.read_bytes()


@settings(max_examples=80, deadline=None, suppress_health_check=FIXTURES_OK)
@given(data=st.data())
def test_mcap_decoder_fuzz(tmp_path, small_mcap_bytes, data):
    raw = bytearray(small_mcap_bytes)
    cut = data.draw(st.integers(0, len(raw)))
    flips = data.draw(st.lists(st.tuples(st.integers(0, len(raw) - 1), st.integers(0, 255)),
                               max_size=4))
    for i, b in flips:
        raw[i] = b
    f = tmp_path / "fuzz.mcap"
    f.write_bytes(bytes(raw[:cut]))
    decoder = data.draw(st.sampled_from(["auto", "mcap"]))
    try:
        rec = open_recording(f, decoder).samples()
    except RecordingError:
        return
    assert rec.sensors.shape[0] > 0


@pytest.mark.parametrize("decoder", ["fast", "mcap"])
def test_truncated_file_reads_up_to_its_last_complete_chunk(tmp_path, params, decoder):
    rec = simulated_recording(TwinSettings(duration_s=20.0), params)
    f = tmp_path / "full.mcap"
    write_recording(f, rec)
    raw = f.read_bytes()
    for frac in (0.3, 0.55, 0.8):
        cut = tmp_path / "cut.mcap"
        cut.write_bytes(raw[: int(len(raw) * frac)])
        back = open_recording(cut, decoder).samples()
        n = back.sensors.shape[0]
        assert back.truncated and 0 < n < rec.sensors.shape[0]
        assert back.sensors.tobytes() == rec.sensors[:n].tobytes()
        assert back.truth.tobytes() == rec.truth[:n].tobytes()
        assert summarise(back)["truncated"] is True
    assert not open_recording(f, decoder).truncated


def test_reference_recording_info():
    assert reference.reference_recording() == reference.SOURCE_TREE == REFERENCE
    info = summarise(load(REFERENCE))
    assert info["samples"] >= 39_993
    assert info["rate_hz"] == pytest.approx(1000.0)
    assert info["gaps"] == []
    assert info["topics"] == {"/sensors": info["samples"], "/truth": info["samples"]}


def test_reference_recording_regenerates_identically(tmp_path, monkeypatch):
    """An installed package, which has no recordings/, simulates the reference into its cache
    folder (appliance.recording.reference), and that gives the committed messages, as
    `make recording` (boomstate sim --duration 40 --seed 1) does; the second call reuses it."""
    monkeypatch.setattr(reference, "SOURCE_TREE", tmp_path / "no-source-tree" / reference.NAME)
    monkeypatch.setenv("BOOMSTATE_CACHE_DIR", str(tmp_path / "cache"))
    f = reference.reference_recording()
    assert f == tmp_path / "cache" / "recordings" / reference.NAME
    assert [p.name for p in f.parent.iterdir()] == [reference.NAME]  # no temporary left
    stamp = f.stat().st_mtime_ns
    assert reference.reference_recording() == f and f.stat().st_mtime_ns == stamp

    def messages(path):
        with path.open("rb") as fh:
            r = make_reader(fh)
            msgs = [(c.topic, m.log_time, m.sequence, m.data)
                    for _, c, m in r.iter_messages(log_time_order=False)]
            meta = {m.name: m.metadata for m in r.iter_metadata()}
        return msgs, meta

    new, new_meta = messages(f)
    old, old_meta = messages(REFERENCE)
    assert len(new) == len(old)
    first = next((i for i, (a, b) in enumerate(zip(new, old, strict=True)) if a != b), None)
    assert first is None, f"message {first} differs: regenerate with `make recording`"
    assert new_meta == old_meta


def test_gaps_are_reported(short):
    s = np.delete(short.sensors, [100, 101, 102, 300])
    info = summarise(Recording(sensors=s))
    assert [(g["after_seq"], g["missing_samples"]) for g in info["gaps"]] == [(99, 3), (299, 1)]
    assert info["absent"]["s1"] == int(np.isnan(s["s1"]).sum()) > 0
