"""Fixed data for the screen tests: a recorded snapshot, and a half minute of them with the
states moving along known curves."""

import copy
import json
import math
from pathlib import Path

from appliance.core.messages import Snapshot

#: a snapshot as it arrives on the socket, decoded as the UI decodes it
WIRE = json.loads((Path(__file__).parent / "snapshot.json").read_text())
SNAPSHOT = Snapshot.from_wire(WIRE)


def snapshots(n: int = 300, dt_s: float = 0.05) -> list[Snapshot]:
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
        out.append(s)
    return out
