"""`boomstate run --foxglove`: a real WebSocket client, as Foxglove is one, sees the live
channels with their schemas, subscribes, and decodes what the appliance estimates, the 3D
crane included; the bytes are those the recording holds."""

import json
import struct
import time

import pytest
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from websockets.sync.client import connect

from appliance.bench.foxglove_client import SUBPROTOCOL
from appliance.recording.proto import CLASSES
from appliance.replay.player import free_tcp_port
from tests.appliance.live import RunningAppliance, send_paced, twin_samples

MESSAGE_DATA = 0x01


def receive_json(ws, op: str) -> dict:
    while True:
        m = ws.recv(timeout=10)
        if isinstance(m, str) and json.loads(m)["op"] == op:
            return json.loads(m)


@pytest.fixture(scope="module")
def live_view(tmp_path_factory):
    port = free_tcp_port()
    app = RunningAppliance(tmp_path_factory.mktemp("foxglove"), "--sensors", "gyro1,s2",
                           "--foxglove", f"127.0.0.1:{port}")
    got: dict[str, list] = {}
    try:
        with connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL],
                     open_timeout=10) as ws:
            info = receive_json(ws, "serverInfo")
            channels = {c["topic"]: c for c in receive_json(ws, "advertise")["channels"]}
            topics = ["/estimates", "/samples", "/crane", "/events"]
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": i, "channelId": channels[t]["id"]} for i, t in enumerate(topics)]}))
            time.sleep(0.3)
            s, vals = twin_samples(1500)
            send_paced(app, s, vals, 0, 1500)
            app.wait_processed(1495)
            deadline = time.monotonic() + 10
            while len(got.get("/estimates", [])) < 149 and time.monotonic() < deadline:
                m = ws.recv(timeout=5)
                if isinstance(m, bytes) and m[0] == MESSAGE_DATA:
                    sub, log_ns = struct.unpack_from("<IQ", m, 1)
                    got.setdefault(topics[sub], []).append((log_ns, m[13:]))
    finally:
        assert app.stop() == 0
    return app, info, channels, got


def test_the_channels_are_advertised_with_their_schemas(live_view):
    _, info, channels, _ = live_view
    assert info["name"] == "boomstate"
    assert {"/samples", "/estimates", "/crane", "/crane/measured", "/events", "/log",
            "/diagnostics"} <= set(channels)
    est = channels["/estimates"]
    assert est["encoding"] == "protobuf" and est["schemaName"] == "boomstate.Estimate"
    assert channels["/crane"]["schemaName"] == "foxglove.SceneUpdate"
    assert channels["/events"]["encoding"] == "json"


def test_a_subscriber_decodes_the_estimates_at_the_live_rate_and_the_crane(live_view):
    """The samples and estimates at [output] foxglove_rate_hz (100 Hz by default): the first
    step of every 10 ms of sensor time, each the very bytes the recording holds."""
    from mcap.reader import make_reader

    app, _, _, got = live_view
    with app.recording().open("rb") as fh:
        recorded = {m.log_time: m.data for _, c, m in make_reader(fh).iter_messages(
            topics=["/estimates"], log_time_order=False)}
    steps = []
    for log_ns, data in got["/estimates"]:
        m = CLASSES["Estimate"]()
        m.ParseFromString(data)
        assert m.t_ns == log_ns and data == recorded[log_ns]  # log time = sensor time
        steps.append(m.t_ns)
    assert len(steps) >= 149 and steps == sorted(steps)
    assert [t // 10_000_000 for t in steps] == sorted(
        {t // 10_000_000 for t in recorded if t <= steps[-1]})  # one step of each 10 ms
    scenes = got["/crane"]
    assert len(scenes) >= 40  # 30 Hz over 1.5 s
    u = SceneUpdate()
    u.ParseFromString(scenes[-1][1])
    assert {e.id for e in u.entities} == {"estimated", "measured"}
    assert 140 <= len(got["/samples"]) <= 160
