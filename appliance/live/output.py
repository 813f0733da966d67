"""Estimates out over UDP at a fixed rate (40 Hz): one msgpack map per datagram, for
visualisers and other consumers on the machine's network.

The map: ``seq``, ``t_ns`` (of the sample the estimate is for), the four states (``theta1``
.. ``omega2``, rad and rad/s), ``sigma_theta1`` .. ``sigma_omega2``, ``nis``, ``flags`` and the
derived outputs (appliance.core.channels.DERIVED_NAMES: strokes, stroke rates, forces, tip
position), and the observer's augmented unknowns with their sigmas where it has them
(``payload_kg``, ``sigma_payload_kg``, ``force_1`` ...: observers.augment).
"""

from __future__ import annotations

import math
import socket
import time

import msgpack
import numpy as np

from appliance.core.channels import DERIVED_NAMES, STATE_NAMES
from observers.model import layout as L
from observers.model.dynamics import derived
from observers.model.geometry import tip_position


def derived_outputs(x: np.ndarray, u: np.ndarray, p: np.ndarray) -> dict[str, float]:
    out = np.zeros(len(DERIVED_NAMES))
    if np.all(np.isfinite(x)) and np.all(np.isfinite(u)):
        derived(x, u, p, out)
    else:
        out[:] = np.nan
    return dict(zip(DERIVED_NAMES, out.tolist(), strict=True))


def pose_points(theta1: float, theta2: float, p: np.ndarray) -> list[list[float]] | None:
    """The crane's outline in the boom plane (m): pillar foot, main boom pivot O1, jib pivot
    O2, tip T; None when an angle is unknown."""
    if not (math.isfinite(theta1) and math.isfinite(theta2)):
        return None
    c1, s1 = math.cos(theta1), math.sin(theta1)
    o1x, o1y = float(p[L.O1X]), float(p[L.O1Y])
    o2x = o1x + c1 * p[L.O2X] - s1 * p[L.O2Y]
    o2y = o1y + s1 * p[L.O2X] + c1 * p[L.O2Y]
    tx, ty = tip_position(theta1, theta2, p)
    return [[o1x, 0.0], [o1x, o1y], [float(o2x), float(o2y)], [float(tx), float(ty)]]


def estimate_map(loop, p: np.ndarray) -> dict:
    m = {"seq": loop.seq, "t_ns": loop.t_ns}
    m.update(zip(STATE_NAMES, loop.x.tolist(), strict=True))
    m.update(zip((f"sigma_{s}" for s in STATE_NAMES), loop.sigma.tolist(), strict=True))
    m["nis"], m["flags"] = loop.nis, loop.flags
    m.update(derived_outputs(loop.x, loop.u, p))
    for name, (v, sigma) in loop.observer.augmented().items():
        m[name], m[f"sigma_{name}"] = v, sigma
    return m


class EstimateSender:
    """Called after every estimation step; sends one datagram every 1/rate_hz seconds."""

    def __init__(self, host: str, port: int, p: np.ndarray, rate_hz: float = 40.0):
        self.target, self.p = (host, port), p
        self.period_ns = int(1e9 / rate_hz)
        self.next_ns = 0
        self.sent = 0
        self.errors = 0
        self.sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET,
                                  socket.SOCK_DGRAM)
        self.sock.setblocking(False)

    def __call__(self, loop) -> None:
        now = time.monotonic_ns()
        if now < self.next_ns:
            return
        self.next_ns = max(self.next_ns + self.period_ns, now)
        try:
            self.sock.sendto(msgpack.packb(estimate_map(loop, self.p)), self.target)
            self.sent += 1
        except OSError:  # nobody listening, or the buffer is full: never stall the loop
            self.errors += 1

    def close(self) -> None:
        self.sock.close()
