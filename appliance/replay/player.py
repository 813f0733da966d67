"""`boomstate sim --udp/--can`: the digital twin played in real time to a live appliance, with
the faults of an industrial network link (loss, reordering, duplication, delay)."""

from __future__ import annotations

import heapq
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from appliance.core.channels import CHANNELS
from appliance.core.errors import BoomstateError
from drivers.twin.source import TwinSettings, TwinSource


@dataclass(frozen=True)
class LinkFaults:
    loss: float = 0.0        # probability a datagram (or CAN cycle) is lost
    reorder: float = 0.0     # probability it is held back and sent after the next one
    duplicate: float = 0.0   # probability it is sent twice
    delay_ms: float = 0.0    # each datagram is delayed by a uniform 0..delay_ms
    seed: int = 7


class Player:
    """Reads the twin ``batch`` samples at a time and hands each batch to ``send(seq, t_ns,
    values)`` at its due time (sensor time of its last sample), with the link's faults."""

    def __init__(self, settings: TwinSettings, send: Callable[[int, np.ndarray, np.ndarray],
                                                                None],
                 batch: int = 1, faults: LinkFaults = LinkFaults()):
        self.twin = TwinSource(settings)
        self.send, self.batch, self.faults = send, batch, faults
        self.rng = np.random.default_rng(faults.seed)
        self.period_ns = int(round(1e9 / settings.rate_hz))
        self.sent = self.lost = self.duplicated = self.reordered = 0

    def play(self, duration_s: float, stop: Callable[[], bool] = lambda: False) -> None:
        """Play ``duration_s`` of the twin (the work cycle repeats); ``stop()`` ends it early.

        Each batch is due at its last sample's sensor time; the link then loses it, sends it
        twice, holds it back until after the next batch, or delays it by up to ``delay_ms``.
        """
        f = self.faults
        n_total = int(round(duration_s * 1e9 / self.period_ns))
        step = self.period_ns * self.batch
        line: list = []  # the link's delay line: (send time, order, seq, t_ns, values)
        order = k = 0
        t0 = time.monotonic_ns() + 5_000_000
        while k < n_total and not stop():
            n = min(self.batch, n_total - k)
            s, _ = self.twin.read(n)
            due = t0 + (k + n - 1) * self.period_ns
            k += n
            r = self.rng.random(4)
            if r[0] < f.loss:
                self.lost += 1
            else:
                at = due + int(r[3] * f.delay_ms * 1e6)
                if r[1] < f.reorder:
                    at += step + 1
                    self.reordered += 1
                copies = 2 if r[2] < f.duplicate else 1
                self.duplicated += copies - 1
                item = (int(s["seq"][0]), s["t_ns"].copy(),
                        np.column_stack([s[c] for c in CHANNELS]))
                for _ in range(copies):
                    heapq.heappush(line, (at, order, *item))
                    order += 1
            self._send_due(line, due)
        self._send_due(line, None)

    def _send_due(self, line: list, until_ns: int | None) -> None:
        while line and (until_ns is None or line[0][0] <= until_ns):
            at, _, seq, t, vals = heapq.heappop(line)
            sleep_until(at)
            self.send(seq, t, vals)
            self.sent += 1


def sleep_until(due_ns: int) -> None:
    """Sleep to within ~0.1 ms of ``due_ns`` (short sleeps on Linux overshoot by ~60 us)."""
    while True:
        left = due_ns - time.monotonic_ns()
        if left <= 0:
            return
        time.sleep(max(left - 80_000, 0) / 1e9 if left > 200_000 else 0)


def udp_sender(target: str, single_float: bool = False, key: bytes | None = None):
    """(send, close, description) for datagrams to ``target`` (HOST:PORT), each signed with
    ``key`` where given (drivers.udp.auth)."""
    import socket

    from drivers.udp.auth import sign
    from drivers.udp.source import parse_address
    from drivers.udp.wire import encode

    try:
        host, port = parse_address(target)
    except ValueError as e:
        raise BoomstateError(f"--udp: {e}") from None
    sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_DGRAM)

    def send(seq: int, t_ns: np.ndarray, values: np.ndarray) -> None:
        data = (encode(seq, int(t_ns[0]), values[0], single_float) if len(t_ns) == 1
                else encode(seq, t_ns, values, single_float))
        if key is not None:
            data = sign(key, data)
        try:
            sock.sendto(data, (host, port))
        except OSError:
            pass  # nobody listening yet: a datagram is lost, as on a real link

    return send, sock.close, f"udp {host}:{port}"


def free_udp_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A UDP port (or with SOCK_STREAM a TCP one) on the loopback that nothing uses now."""
    s = socket.socket(socket.AF_INET, kind)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def free_tcp_port() -> int:
    return free_udp_port(socket.SOCK_STREAM)
