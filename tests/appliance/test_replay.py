"""Replay: a live run's recording fed through the live code path again gives the recorded
estimates bit for bit (UKF and PF, with toggles, switches and a faulty link); differences are
located; cut-off files replay; a paced replay keeps the recorded time."""

import json
import math
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from appliance.cli.main import main
from appliance.recording.files import open_recording
from appliance.replay.report import compare
from appliance.replay.session import ReplayOptions, replay
from drivers.udp.wire import encode
from tests.appliance.live import RunningAppliance, twin_samples
from tests.cuda_host import host_library


def faulty_live_run(tmp_path, *args) -> RunningAppliance:
    """2.5 s of the twin with duplicates, reordering and loss; commands on the way."""
    app = RunningAppliance(tmp_path, "--loop-reorder-ms", "2", *args)
    s, vals = twin_samples(2500)
    rng = np.random.default_rng(3)
    order = [k for k in range(2500) if rng.random() > 0.01]  # 1 % lost
    for i in range(10, len(order) - 1, 97):
        order[i], order[i + 1] = order[i + 1], order[i]  # reordered
    try:
        t0 = time.monotonic()
        for n, k in enumerate(order):
            d = encode(int(s["seq"][k]), int(s["t_ns"][k]), vals[k], True)
            app.send(d)
            if n % 131 == 0:
                app.send(d)  # duplicated
            if n == 800:
                assert app.client.request("set_sensors", sensors="all")["ok"]
            if n == 1500:
                r = app.client.request("set_observer", observer="pf", particles=256, seed=9)
                assert r["ok"]
            if n == 2000:
                assert app.client.request("set_sensors", sensors="gyro1")["ok"]
            while time.monotonic() < t0 + (n + 1) / 1000:
                time.sleep(0.0002)
        app.wait_processed(len(order) - 5)
    finally:
        assert app.stop() == 0
    return app


@pytest.fixture(scope="module")
def live_ukf(tmp_path_factory):
    return faulty_live_run(tmp_path_factory.mktemp("live-ukf"), "--sensors", "gyro1,s2")


def test_replay_of_a_live_run_gives_its_estimates_bit_for_bit(live_ukf):
    r = replay(live_ukf.recording())
    c = r["compare"]
    assert c["identical"], c
    assert c["replayed_steps"] == c["recorded_steps"] > 2400
    rec = open_recording(live_ukf.recording()).as_received()
    assert [e["event"] for e in rec.events if e["event"] in ("sensors", "observer")] == \
        ["sensors", "observer", "sensors"]
    assert r["observer"] == "pf" and r["sensors"] == "gyro1"


def test_replay_of_a_particle_filter_run_is_exact_too(tmp_path):
    app = faulty_live_run(tmp_path, "--observer", "pf", "--particles", "512", "--sensors",
                          "s2,gyro1")
    c = replay(app.recording())["compare"]
    assert c["identical"], c


def test_a_difference_is_located(live_ukf):
    rec = open_recording(live_ukf.recording()).as_received()
    blocks = []
    replay_report = replay(live_ukf.recording())
    e = replay_report["estimates"]
    for k in range(0, len(e["seq"]), 100):
        blocks.append({n: v[k:k + 100].copy() for n, v in e.items()})
    blocks[3]["sigma"][17, 1] *= 1.01
    c = compare(rec, blocks)
    assert not c["identical"] and c["first_difference"]["step"] == 317
    assert c["first_difference"]["column"] == "sigma"
    blocks[3]["sigma"][17, 1] /= 1.01
    blocks[5]["P"][40, 2, 2] = np.nextafter(blocks[5]["P"][40, 2, 2], 1.0)  # one ulp
    c = compare(rec, blocks)  # each step carries its CRC: the very step is named
    assert not c["identical"] and c["first_difference"]["step"] == 540
    assert c["first_difference"]["column"] == "full-precision x or P (CRC)"
    blocks[5]["P"][40, 2, 2] = np.nextafter(blocks[5]["P"][40, 2, 2], 0.0)
    blocks[2]["x"][5, 0] = np.nextafter(blocks[2]["x"][5, 0], 1.0)  # below float32's grain
    c = compare(rec, blocks)
    assert not c["identical"] and c["first_difference"]["step"] == 205
    assert c["first_difference"]["column"] == "full-precision x or P (CRC)"
    blocks[2]["x"][5, 0] = np.nextafter(blocks[2]["x"][5, 0], 0.0)
    blocks[1]["payload"][3, 1] *= 1.5  # the payload's variance
    c = compare(rec, blocks)
    assert not c["identical"] and c["first_difference"]["step"] == 103
    assert c["first_difference"]["column"] == "sigma_payload_kg"


def test_re_estimation_with_other_options_writes_a_file(live_ukf, tmp_path, capsys):
    out = tmp_path / "again.csv"
    assert main(["replay", str(live_ukf.recording()), "--observer", "ukf", "--sensors",
                 "all", "--out", str(out)]) == 0
    lines = out.read_text().splitlines()
    assert lines[0].startswith("t_ns,seq,flags,mask,theta1") and len(lines) > 2400
    r = replay(live_ukf.recording(), ReplayOptions(observer="ukf", sensors="all"))
    first = lines[1].split(",")
    e = r["estimates"]
    assert int(first[0]) == e["t_ns"][0] and float(first[4]) == e["x"][0, 0]
    assert "identical" not in capsys.readouterr().out  # other options: nothing to compare


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_file_cut_off_anywhere_replays_up_to_its_last_complete_chunk(live_ukf, tmp_path,
                                                                       seed):
    src = live_ukf.recording()
    data = src.read_bytes()
    cut = int(np.random.default_rng(seed).integers(len(data) // 4, len(data) - 100))
    f = tmp_path / "cut.mcap"
    f.write_bytes(data[:cut])
    r = replay(f)
    assert r["truncated"] and r["steps"] < 2500
    assert r["compare"]["identical"], r["compare"]


def test_a_paced_replay_keeps_the_recorded_time(live_ukf, tmp_path):
    shutil.copy(live_ukf.recording(), tmp_path / "r.mcap")
    t0 = time.monotonic()
    r = replay(tmp_path / "r.mcap", ReplayOptions(speed=1.0, t_to=1.0))
    wall = time.monotonic() - t0
    assert 0.95 <= r["recorded_span_s"] <= 1.0
    assert r["recorded_span_s"] <= wall < r["recorded_span_s"] + 2.0
    assert r["pace_error_mean_us"] < 2000  # typically ~0.1 ms here; a busy CI box is slower


def test_estimate_scores_the_virtual_sensors_against_the_recorded_ones(live_ukf, capsys):
    assert main(["estimate", str(live_ukf.recording()), "--sensors", "gyro1,s2", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert set(r["rmse_vs_measured"]) == {"theta1", "omega2"}  # what gyro1,s2 leaves out
    assert 0 < r["rmse_vs_measured"]["theta1"] < 0.2 and r["rmse"] is None


def test_a_run_of_batched_datagrams_replays_bit_for_bit(tmp_path):
    """Datagrams of 16 samples into a small ring: the replay polls before the ring fills, and
    its runs of samples (one whole-run call each) give the live run's estimates."""
    from tests.appliance.live import send_paced

    app = RunningAppliance(tmp_path, "--input-ring", "64", "--sensors", "s2,gyro1")
    s, vals = twin_samples(1600)
    try:
        send_paced(app, s, vals, 0, 1600, batch=16)
        app.wait_processed(1590)
    finally:
        assert app.stop() == 0
    r = replay(app.recording())
    assert r["compare"]["identical"], r["compare"]
    assert r["compare"]["replayed_steps"] == 1600 and r["counters"]["overflows"] == 0


def test_re_estimation_on_the_cuda_backend_gives_the_numba_filter_s_bits(live_ukf, monkeypatch):
    """--backend cuda, here on the host build of the CUDA library (the same C API and shared
    step code): through the same loop, batches and per-sample calls, 256 particles (one
    block, sums in the same order) give the very bits of the numba filter run as the library
    runs it: the crane's 4 states, without unknowns or the consider term."""
    import observers.factory as factory

    four = factory.load_pf_tuning().with_values(augment="off", torque_error=(0.0, 0.0))
    monkeypatch.setattr(factory, "load_pf_tuning", lambda path=None: four)
    monkeypatch.setenv("BOOMSTATE_CUDA_LIB", str(host_library()))
    runs = {b: replay(live_ukf.recording(), ReplayOptions(observer="pf", particles=256, seed=5,
                                                          backend=b, sensors="s2,gyro1"))
            for b in ("serial", "cuda")}
    assert runs["cuda"]["observer_settings"]["backend"] == "cuda"
    a, b = runs["serial"]["estimates"], runs["cuda"]["estimates"]
    assert len(a["seq"]) > 2400
    for name in ("seq", "x", "P", "nis", "flags"):
        assert np.array_equal(a[name], b[name], equal_nan=name == "nis"), name


def test_particle_filter_options_need_the_particle_filter(live_ukf, capsys):
    assert main(["replay", str(live_ukf.recording()), "--backend", "cuda"]) == 2
    assert "give --observer pf" in capsys.readouterr().err


ROOT = Path(__file__).resolve().parents[2]
FORMAT1 = Path(__file__).parent / "data" / "format1-udp-ukf.mcap"


def test_a_recording_of_the_earlier_format_still_reads_and_replays_bit_for_bit(tmp_path):
    """tests/appliance/data/format1-udp-ukf.mcap: 3 s of `boomstate run --sensors gyro1,s2`
    fed by `sim --udp --seed 12`, switched to all four sensors after 1.5 s, recorded as msgpack
    column blocks by the version before the protobuf recordings. That version's UKF did not
    estimate the cylinders' wear, its payload walked alike with every set and had no step
    detector (nor held the forces at a payload step), and its omega2 took the lower noise only
    with both angles measured (not with gyro1,s2): replayed with that tuning (`--tuning`),
    the estimates are the recorded ones to the bit; with the shipped tuning they are not."""
    rec = open_recording(FORMAT1).as_received()
    assert rec.format == 1 and len(rec.samples["seq"]) == len(rec.estimates["seq"]) == 3000
    assert [e["event"] for e in rec.events] == ["start", "command", "sensors", "stop"]
    shipped = (ROOT / "observers" / "observers.toml").read_text()
    assert "estimate_wear = true" in shipped
    no_wear = tmp_path / "observers.toml"
    walk = "payload_angles_measured_kg2_per_s = 3.0e2"
    assert walk in shipped
    step = "payload_kg2_per_s = 9.0e4"
    assert step in shipped
    rates = "q_omega2_angles_measured_rad2_per_s3 = 3.0e-4"
    assert rates in shipped
    hold = "hold_nis = 5.0"
    assert hold in shipped
    no_wear.write_text(shipped.replace("estimate_wear = true", "estimate_wear = false")
                       .replace(walk, "payload_angles_measured_kg2_per_s = 0.0")
                       .replace(step, "payload_kg2_per_s = 0.0")
                       .replace(rates, "q_omega2_angles_measured_rad2_per_s3 = 0.0")
                       .replace(hold, "hold_nis = 0.0"))
    assert not replay(FORMAT1)["compare"]["identical"]
    r = replay(FORMAT1, ReplayOptions(tuning=str(no_wear)))
    assert r["compare"]["identical"], r["compare"]
    assert r["compare"]["compared_steps"] == 3000 and r["sensors"] == "s1,s2,gyro1,gyro2"


def test_every_message_of_a_live_recording_decodes_with_mcaps_reader(live_ukf):
    """As Foxglove would read it: every channel has a schema in the file (protobuf with its
    descriptors, or JSON Schema), and mcap's reader with the protobuf decoder (and a JSON
    one) decodes every message; samples and steps are logged at sensor time."""
    from mcap.decoder import DecoderFactory as McapDecoderFactory
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    class JsonDecoder(McapDecoderFactory):
        def decoder_for(self, message_encoding, schema):
            return json.loads if message_encoding == "json" else None

    topics: dict[str, list] = {}
    with live_ukf.recording().open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory(), JsonDecoder()])
        for schema, channel, message, body in reader.iter_decoded_messages(
                log_time_order=False):
            assert schema is not None and schema.encoding in ("protobuf", "jsonschema")
            topics.setdefault(channel.topic, []).append((message.log_time, body))
    assert set(topics) >= {"/samples", "/estimates", "/raw/udp", "/events", "/log",
                           "/diagnostics", "/crane"}
    rec = open_recording(live_ukf.recording()).as_received()
    assert sum(map(len, topics.values())) == rec.messages
    from appliance.recording.mcap_read import as_recording

    listed = as_recording(rec).topics  # what `boomstate info` lists
    assert {t: listed[t] for t in ("/log", "/crane", "/crane/measured")} == \
        {t: len(topics[t]) for t in ("/log", "/crane", "/crane/measured")}
    est = topics["/estimates"][-1][1]
    assert est.DESCRIPTOR.full_name == "boomstate.Estimate" and est.sigma_theta1 > 0
    # the payload as a virtual sensor: estimated by both observers with gyro1,s2 and gyro1
    assert all(math.isfinite(m.payload_kg) and m.sigma_payload_kg > 0
               for _, m in topics["/estimates"])
    assert np.array_equal(rec.estimates["payload_kg"],
                          [np.float32(m.payload_kg) for _, m in topics["/estimates"]])
    assert est.seq == rec.estimates["seq"][-1] and est.theta1 == rec.estimates["x"][-1, 0]
    assert topics["/log"][0][1].DESCRIPTOR.full_name == "foxglove.Log"
    crane = topics["/crane"]  # the 3D crane at 30 Hz of sensor time
    assert crane[0][1].DESCRIPTOR.full_name == "foxglove.SceneUpdate"
    span_s = (rec.estimates["t_ns"][-1] - rec.estimates["t_ns"][0]) / 1e9
    assert len(crane) >= 30 * span_s - 2
    assert {e.id for _, m in crane for e in m.entities} == {"estimated", "measured"}
    by_t = dict(zip(rec.estimates["t_ns"].tolist(), rec.estimates["x"][:, 2], strict=True))
    readings = [(t, m.theta2) for t, m in topics["/crane/measured"]]
    assert len(readings) == len(crane)
    before = rec.estimates["t_ns"][1400]  # the UKF with s2 measured: its angle, estimated
    assert max(abs(th - by_t[t]) for t, th in readings if t < before) < 1e-3
    assert [b["event"] for _, b in topics["/events"]] == [e["event"] for e in rec.events]
    # log time = sensor time
    assert [t for t, _ in topics["/estimates"]] == rec.estimates["t_ns"].tolist()
    assert [t for t, _ in topics["/samples"]] == rec.samples["t_ns"].tolist()
    span = (rec.samples["t_ns"][0], rec.samples["t_ns"][-1])
    for topic in ("/raw/udp", "/events", "/log", "/diagnostics"):  # by the receive offset
        assert all(span[0] - 2e9 <= t <= span[1] + 2e9 for t, _ in topics[topic]), topic


def test_a_run_on_a_tared_crane_replays_as_recorded_after_its_file_is_gone(tmp_path):
    """The appliance ran with a tared crane's parameter file; the recording's observer_crane
    record holds what it ran with, so the replay is bit for bit with the file deleted (as on a
    laptop, or after the crane is tared again), and differs with the shipped crane given."""
    crane = tmp_path / "crane.toml"
    crane.write_text((ROOT / "observers" / "model" / "patu655.toml").read_text()
                     + '\n[calibration]\njib_mass_offset = { value = 21.5, unit = "kg", '
                       'source = "test" }\n')
    app = RunningAppliance(tmp_path, "--sensors", "all", "--observer-params", str(crane))
    s, vals = twin_samples(1500)
    try:
        for k in range(1500):
            app.send(encode(int(s["seq"][k]), int(s["t_ns"][k]), vals[k], True))
            if k % 50 == 49:
                time.sleep(0.05)
        app.wait_processed(1495)
    finally:
        assert app.stop() == 0, app.output()
    rec = open_recording(app.recording()).as_received()
    assert rec.metadata["observer_crane"]["calibration.jib_mass_offset"] == "21.5"
    crane.unlink()
    r = replay(app.recording())
    assert r["compare"]["identical"], r["compare"]
    shipped = replay(app.recording(), ReplayOptions(
        params=str(ROOT / "observers" / "model" / "patu655.toml")))
    assert not shipped["compare"]["identical"]
