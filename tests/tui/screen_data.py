"""Fixed data for the screen tests: a recorded snapshot, and a half minute of them with the
states moving along known curves."""

import copy
import json
import math
from pathlib import Path

from appliance.core.messages import Snapshot
from appliance.recording.scene import Geometry, crane_lines
from observers.model.params import load_params

#: a snapshot as it arrives on the socket, decoded as the UI decodes it
WIRE = json.loads((Path(__file__).parent / "snapshot.json").read_text())
SNAPSHOT = Snapshot.from_wire(WIRE)


def snapshots(n: int = 300, dt_s: float = 0.05) -> list[Snapshot]:
    """Fifteen seconds at 20 Hz: s2 and gyro1 used; theta1 estimated 0.05 rad off the s1
    that the filter does not see; a burst of NIS above its band; gyro2 losing one sample in
    ten; s1 stale at the end; the payload and a gyro bias estimated."""
    g = Geometry.of(load_params())
    out = []
    for k in range(n):
        s = copy.deepcopy(SNAPSHOT)
        t = 10.0 + k * dt_s
        s.seq, s.t_ns = 10_000 + 50 * k, int(t * 1e9)
        s.sensors = {"s1": False, "s2": True, "gyro1": True, "gyro2": False}
        th1, th2 = 0.3 + 0.4 * math.sin(0.3 * t), -1.0 + 0.3 * math.cos(0.25 * t)
        s.state.update(theta1=th1 + 0.05, theta2=th2 + 0.001,
                          omega1=0.12 * math.cos(0.3 * t), omega2=-0.075 * math.sin(0.25 * t))
        s.measured_state.update(theta1=th1, theta2=th2, omega1=0.12 * math.cos(0.3 * t),
                                omega2=None)
        s.sigma.update(theta1=0.02, theta2=0.0005, omega1=0.001, omega2=0.005)
        s.nis = 0.5 + (k % 7) * 0.4 + (12.0 if 200 <= k < 215 else 0.0)  # a burst above
        # every channel at 1 kHz but gyro2, which loses one sample in ten; s1 stale at the end
        s.seen = {c: int(k * 50 * (0.9 if c == "gyro2" else 1.0))
                  for c in ("s1", "s2", "gyro1", "gyro2", "p1a", "p1b", "p2a", "p2b")}
        s.stale = ["s1"] if k >= n - 5 else []
        s.unknowns = {"payload_kg": [243.6, 4.2], "bias_gyro1": [-0.00278, 3e-5]}
        s.pose = {**s.pose, "estimate_parts": crane_lines(th1 + 0.05, th2 + 0.001, g),
                  "measured_parts": crane_lines(th1, th2, g)}
        out.append(s)
    return out
