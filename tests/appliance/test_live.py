"""The appliance as a user runs it: `boomstate run` fed over UDP, watched and steered over
the control socket, stopped by SIGTERM or killed, its recording read back."""

import json
import math
import os
import signal
import socket
import time

import msgpack
import numpy as np
import pytest

from appliance.cli.main import main
from appliance.core.channels import CHANNELS, parse_sensor_set
from appliance.core.messages import Snapshot
from appliance.recording.files import load, open_recording
from drivers.udp.wire import encode
from observers.estimate import estimate
from observers.model.params import load_params
from observers.tuning import load_tuning
from observers.ukf import Ukf
from tests.appliance.live import RunningAppliance, send_paced, twin_samples


def test_run_estimates_every_sample_obeys_commands_and_finishes_its_file(tmp_path):
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    out.bind(("127.0.0.1", 0))
    out.settimeout(5.0)
    app = RunningAppliance(tmp_path, "--sensors", "gyro1,s2", "--output-udp",
                           f"127.0.0.1:{out.getsockname()[1]}")
    s, vals = twin_samples(3000)
    try:
        send_paced(app, s, vals, 0, 1500, batch=5)
        snap = app.wait_processed(1500)
        assert snap["sensors"] == {"s1": False, "s2": True, "gyro1": True, "gyro2": False}
        reply = app.client.request("set_sensors", sensors=["s1", "s2", "gyro1", "gyro2"])
        assert reply["ok"] and reply["sensors"] == "s1,s2,gyro1,gyro2"
        bad = app.client.request("set_sensors", sensors="gyro9")
        assert not bad["ok"] and "gyro9" in bad["error"]
        send_paced(app, s, vals, 1500, 3000)
        snap = app.wait_processed(3000)
        assert all(snap["sensors"].values())
        assert snap["counters"]["samples"] == 3000 and snap["counters"]["malformed"] == 0
        assert snap["timing"]["steps"] == 3000 and snap["backlog"] == 0
        assert abs(snap["state"]["theta2"] - snap["measured_state"]["theta2"]) < 0.01
        est = msgpack.unpackb(out.recv(4096))  # the 40 Hz estimate stream
        assert {"seq", "theta1", "sigma_theta1", "tip_x_m", "force1_n", "payload_kg",
                "sigma_payload_kg", "bias_gyro1"} <= set(est)  # from the gyro1,s2 part
        assert 0 < est["sigma_payload_kg"] <= 200
        assert set(snap["unknowns"]) == {"force_1", "force_2", "payload_kg", "bias_gyro1",
                                         "bias_gyro2", "wear_1", "wear_2"}
        assert snap["mismatch"] is False
    finally:
        rc = app.stop()
        out.close()
    assert rc == 0, app.output()
    rec = open_recording(app.recording()).as_received()
    assert not rec.truncated
    assert len(rec.raw_udp) == 300 + 1500 and len(rec.samples["seq"]) == 3000
    np.testing.assert_array_equal(rec.estimates["seq"], np.arange(3000))
    np.testing.assert_array_equal(rec.samples["values"], vals.astype(np.float32))
    masks = rec.estimates["mask"]
    assert masks[0] == 0b0110 and masks[-1] == 0b1111
    events = [e["event"] for e in rec.events]
    assert events[0] == "start" and "sensors" in events and events[-1] == "stop"
    assert rec.diagnostics and "timing" in rec.diagnostics[-1]
    assert rec.metadata["config"]["observer.sensors"] == '"gyro1,s2"'  # JSON
    assert rec.metadata["observer_crane"] == load_params().as_metadata()  # what it estimated with
    # the same samples estimated from the file give the live estimates, up to the toggle
    offline = estimate(Ukf(load_params(), load_tuning()), load(app.recording()).sensors,
                       parse_sensor_set("gyro1,s2"))
    before = int(np.argmax(masks != 0b0110))
    assert 1500 <= before < 3000
    np.testing.assert_array_equal(offline.x[:before].astype(np.float32),
                                  rec.estimates["x"][:before])


def test_kill_9_loses_at_most_the_last_second(tmp_path, capsys):
    app = RunningAppliance(tmp_path)
    s, vals = twin_samples(4000)
    try:
        send_paced(app, s, vals, 0, 4000, batch=4)
        app.wait_processed(4000)
    finally:
        app.stop(signal.SIGKILL)
    rec = open_recording(app.recording()).as_received()
    assert rec.truncated
    n = len(rec.samples["seq"])
    assert 4000 - 1300 <= n <= 4000  # flushed every second (and 0.1 s of queueing)
    np.testing.assert_array_equal(rec.samples["seq"], np.arange(n))
    assert len(rec.estimates["seq"]) >= n - 200
    assert main(["info", str(app.recording())]) == 0
    out = capsys.readouterr().out
    assert "TRUNCATED" in out and f"samples   {n}" in out and "/estimates" in out


def bad_datagrams(rng):
    good = encode(0, 0, [1.0] * 8)
    yield rng.bytes(40)
    yield good[: len(good) // 2]
    yield b"\x00" * 9000
    yield msgpack.packb({"seq": "one", "t_ns": 5})
    yield msgpack.packb([1, 2, 3])
    yield msgpack.packb({"seq": 5, "t_ns": -1})
    yield msgpack.packb({"seq": 5, "t_ns": 2**63})
    yield msgpack.packb({"seq": 2**64 - 1, "t_ns": 5})
    yield msgpack.packb({"seq": 5, "t_ns": [1, 2], "s1": [1.0]})


def test_bad_input_is_counted_and_recorded_and_every_good_sample_estimated(tmp_path):
    app = RunningAppliance(tmp_path, "--loop-reorder-ms", "0")
    s, vals = twin_samples(1200)
    rng = np.random.default_rng(5)
    sent_raw = 0
    try:
        send_paced(app, s, vals, 0, 200)
        sent_raw += 200
        n_bad = 0
        for k in range(200, 1000):
            v = vals[k]
            if k % 113 == 0:  # NaN and inf values: those channels absent, the sample kept
                v = v.copy()
                v[0], v[2] = math.nan, math.inf
            app.send(encode(int(s["seq"][k]), int(s["t_ns"][k]), v))
            sent_raw += 1
            if k % 40 == 0:
                for d in bad_datagrams(rng):
                    app.send(d)
                    n_bad += 1
                    sent_raw += 1
            if k % 97 == 0:  # a duplicate and an old one re-sent (reversed sequence)
                app.send(encode(int(s["seq"][k]), int(s["t_ns"][k]), vals[k]))
                app.send(encode(int(s["seq"][k - 50]), int(s["t_ns"][k - 50]), vals[k - 50]))
                sent_raw += 2
            if k % 151 == 0:  # a sequence number far ahead: a jump the next sample disowns
                app.send(encode(k + 5000, int(s["t_ns"][k]) + 1, vals[k]))
                sent_raw += 1
            if k % 10 == 0:
                time.sleep(0.004)
        snap = app.wait_processed(800 + 200, timeout=20)
        assert app.proc.poll() is None
        c = snap["counters"]
        assert c["malformed"] == n_bad and c["duplicates"] == 16 and c["late"] == 0
        assert c["bad_values"] == 7  # inf, not NaN (nil)
        assert snap["loop"]["unconfirmed_jumps"] == 5 and snap["loop"]["bad_time"] == 0
        assert c["restarts"] == 0 and c["gaps"] == 0
    finally:
        rc = app.stop()
    assert rc == 0
    rec = open_recording(app.recording()).as_received()
    assert len(rec.raw_udp) >= sent_raw
    good = set(range(1000))
    assert good <= set(rec.estimates["seq"].tolist())


def test_the_control_socket_answers_bad_commands_and_survives_bad_frames(tmp_path):
    app = RunningAppliance(tmp_path)
    try:
        assert app.client.request("frobnicate")["ok"] is False
        r = app.client.request("set_observer", observer="pf", particles=3)
        assert not r["ok"] and "particles must be in [16, " in r["error"]
        r = app.client.request("set_sensors", sensors="gyro9")  # decodes, fails carried out
        assert not r["ok"] and "gyro9" in r["error"]
        r = app.client.request("record", action="pause")
        assert not r["ok"]
        # a key the command does not have (bytes the recorder cannot write as JSON) and a
        # particle count of inf: refused by the typed decode, and nothing dies
        r = app.client.request("status", x=b"\x00\xff")
        assert not r["ok"] and "status: unknown key 'x'" in r["error"]
        r = app.client.request("set_observer", observer="pf", particles=math.inf)
        assert not r["ok"] and "particles must be a whole number" in r["error"]
        assert app.client.request("status")["ok"]  # the control thread is alive
        raw = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        raw.connect(app.sock_path)
        raw.sendall(b"\xff\xff\xff\xff")  # a frame far over the limit
        raw.settimeout(5)
        assert raw.recv(4096)  # an error frame, then the connection is closed
        raw.close()
        sub = app.client.request("subscribe", rate_hz=100)
        assert sub["ok"] and sub["rate_hz"] == pytest.approx(40.0)
        assert app.client.next_snapshot()["type"] == "snapshot"
    finally:
        assert app.stop() == 0
    rec = open_recording(app.recording()).as_received()
    assert not rec.truncated  # the recorder lived to finish its file
    # what decoded is recorded with its outcome; what did not decode never reaches the file
    commands = [e for e in rec.events if e["event"] == "command"]
    assert [(c["cmd"], c["ok"]) for c in commands] == [("set_sensors", False), ("status", True)]
    assert commands[0]["sensors"] == "gyro9" and "gyro9" in commands[0]["error"]
    assert all("x" not in c for c in commands)


def test_changes_past_the_appliances_budget_are_refused_and_not_recorded(tmp_path):
    """Resets from two clients as fast as they go: a burst of CHANGES_BURST is carried out
    (about, with what the budget refills meanwhile), the rest refused as busy and never
    recorded; reading commands are not in the budget."""
    from appliance.core.framing import ControlClient
    from appliance.live.runtime import CHANGES_BURST, CHANGES_PER_S

    app = RunningAppliance(tmp_path)
    other = None
    try:
        other = ControlClient(app.sock_path)
        t0 = time.monotonic()
        replies = [c.request("reset") for _ in range(20) for c in (app.client, other)]
        spent = time.monotonic() - t0
        ok = sum(r["ok"] for r in replies)
        assert CHANGES_BURST <= ok <= CHANGES_BURST + 1 + CHANGES_PER_S * spent
        assert all("busy" in r["error"] for r in replies if not r["ok"])
        assert app.client.request("status")["ok"]
    finally:
        if other is not None:
            other.close()
        assert app.stop() == 0
    rec = open_recording(app.recording()).as_received()
    resets = [e for e in rec.events if e["event"] == "command" and e["cmd"] == "reset"]
    assert len(resets) == ok and all(e["ok"] for e in resets)


def test_status_reads_a_running_appliance_as_its_snapshot(tmp_path, capsys):
    app = RunningAppliance(tmp_path, "--sensors", "gyro1,s2")
    s, vals = twin_samples(500)
    try:
        send_paced(app, s, vals, 0, 500, batch=10)
        app.wait_processed(500)
        assert main(["status", "--socket", app.sock_path]) == 0
        out = capsys.readouterr().out.splitlines()
        assert out[0].startswith(f"udp:127.0.0.1:{app.port} -> ukf, sensors s2,gyro1; ")
        assert [line.split()[0] for line in out[1:5]] == ["theta1", "omega1", "theta2",
                                                           "omega2"]
        assert out[-1] == "  health: ok" and "recording: " in out[-2]
        assert main(["status", "--socket", app.sock_path, "--json"]) == 0
        wire = json.loads(capsys.readouterr().out)
        assert Snapshot.from_wire(wire).loop["processed"] == 500
    finally:
        assert app.stop() == 0
    assert main(["status", "--socket", str(tmp_path / "none.sock")]) == 2
    assert "no appliance at" in capsys.readouterr().err


def test_switching_to_the_particle_filter_at_run_time(tmp_path):
    app = RunningAppliance(tmp_path, "--sensors", "gyro1,s2")
    s, vals = twin_samples(2000)
    try:
        send_paced(app, s, vals, 0, 1000, batch=10)
        app.wait_processed(1000)
        r = app.client.request("set_observer", observer="pf", particles=512, seed=3)
        assert r["ok"] and r["observer"] == "pf" and r["particles"] == 512
        send_paced(app, s, vals, 1000, 2000, batch=10)
        snap = app.wait_processed(2000)
        assert snap["observer"]["observer"] == "pf"
        assert abs(snap["state"]["theta2"] - snap["measured_state"]["theta2"]) < 0.01
    finally:
        assert app.stop() == 0
    rec = open_recording(app.recording()).as_received()
    ev = [e for e in rec.events if e["event"] == "observer"]
    assert ev and ev[0]["particles"] == 512 and ev[0]["seed"] == 3
    assert len(rec.estimates["seq"]) == 2000


def test_a_channel_name_list_is_the_snapshot_vocabulary():
    assert CHANNELS[:4] == ("s1", "s2", "gyro1", "gyro2")


def test_with_a_udp_key_the_appliance_takes_signed_datagrams_only(tmp_path):
    """`--input-udp-key FILE`: the signed stream is estimated whole; a forged unsigned
    datagram between its samples is rejected, and so is not recorded."""
    from drivers.udp.auth import load_key, sign

    key_file = tmp_path / "udp.key"
    key_file.write_bytes(os.urandom(32))
    key = load_key(key_file)
    app = RunningAppliance(tmp_path, "--input-udp-key", str(key_file))
    s, vals = twin_samples(300)
    try:
        for k in range(300):
            app.send(sign(key, encode(int(s["seq"][k]), int(s["t_ns"][k]), vals[k])))
            if k == 150:
                app.send(encode(int(s["seq"][k]) + 1, int(s["t_ns"][k]) + 1, vals[k] * 2))
            if k % 10 == 0:
                time.sleep(0.004)
        snap = app.wait_processed(300, timeout=20)
        assert snap["counters"]["rejected"] == 1 and snap["counters"]["duplicates"] == 0
    finally:
        assert app.stop() == 0
    rec = open_recording(app.recording()).as_received()
    assert len(rec.raw_udp) == 300 and sorted(rec.samples["seq"].tolist()) == list(range(300))
