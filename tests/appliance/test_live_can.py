"""The appliance on the CAN path: python-can's virtual bus, the twin's frames sent into it."""

import time

import numpy as np

from appliance.config import load_config
from appliance.core.framing import ControlClient
from appliance.live.runtime import Appliance
from appliance.recording.files import open_recording
from drivers.canbus.source import can_sender
from tests.appliance.live import twin_samples


def test_the_appliance_estimates_can_cycles_and_records_the_frames(tmp_path):
    cfg = load_config(None, {"input.can": "virtual:test-live-can", "record.dir": str(tmp_path),
                             "control.socket": str(tmp_path / "c.sock"),
                             "observer.sensors": "gyro1,s2",
                             "input.can_cycle_timeout_ms": 500.0})  # see test_can.py
    app = Appliance(cfg)
    send, close, _ = can_sender("virtual:test-live-can", 1000.0)
    s, vals = twin_samples(1000)
    app.start()
    try:
        t0 = time.monotonic()
        for k in range(1000):
            send(int(s["seq"][k]), s["t_ns"][k:k + 1], vals[k:k + 1])
            while time.monotonic() < t0 + (k + 1) / 1000:
                time.sleep(0.0002)
        t_end = time.monotonic() + 10.0
        while app.loop.stats["processed"] < 1000 and time.monotonic() < t_end:
            time.sleep(0.01)
        c = ControlClient(str(tmp_path / "c.sock"))
        snap = c.request("snapshot")["snapshot"]
        c.close()
    finally:
        close()
        app.stop()
    assert snap["source"] == "can:virtual:test-live-can"
    assert snap["loop"]["processed"] == 1000 and snap["counters"]["incomplete"] == 0
    assert abs(snap["state"]["theta2"] - snap["measured_state"]["theta2"]) < 0.01
    rec = open_recording(next(tmp_path.glob("*.mcap"))).as_received()
    assert len(rec.raw_can) == 3000 and {r[1] for r in rec.raw_can} == {0x100, 0x101, 0x102}
    # each frame's own timestamp is recorded beside the read time: replay unwraps by it
    assert all(r[3] > 0 for r in rec.raw_can)
    np.testing.assert_array_equal(rec.estimates["seq"], np.arange(1000))
    # the DBC's resolution: 0.01 mm, 12 bit pressures, 131 LSB per deg/s
    err = np.abs(rec.samples["values"][:, :2] - vals[:, :2])
    assert err.max() <= 0.5e-5 + 1e-12
