"""Estimates out over UDP at a fixed rate (40 Hz): one msgpack map per datagram, for
visualisers and other consumers on the machine's network.

The map: ``seq``, ``t_ns`` (of the sample the estimate is for), the four states (``theta1``
.. ``omega2``, rad and rad/s), ``sigma_theta1`` .. ``sigma_omega2``, ``nis``, ``flags`` and the
derived outputs (appliance.types.DERIVED_NAMES: strokes, stroke rates, forces, tip position).
"""

from __future__ import annotations

import socket
import time

import msgpack
import numpy as np

from appliance.types import DERIVED_NAMES, STATE_NAMES
from observers.kernels.model import derived


def derived_outputs(x: np.ndarray, u: np.ndarray, p: np.ndarray) -> dict[str, float]:
    out = np.zeros(len(DERIVED_NAMES))
    if np.all(np.isfinite(x)) and np.all(np.isfinite(u)):
        derived(x, u, p, out)
    else:
        out[:] = np.nan
    return dict(zip(DERIVED_NAMES, out.tolist(), strict=True))


def estimate_map(loop, p: np.ndarray) -> dict:
    m = {"seq": loop.seq, "t_ns": loop.t_ns}
    m.update(zip(STATE_NAMES, loop.x.tolist(), strict=True))
    m.update(zip((f"sigma_{s}" for s in STATE_NAMES), loop.sigma.tolist(), strict=True))
    m["nis"], m["flags"] = loop.nis, loop.flags
    m.update(derived_outputs(loop.x, loop.u, p))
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
