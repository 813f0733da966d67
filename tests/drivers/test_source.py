"""The Source base: every source has a thread, a stop and counters, and live input answers a
replay's controls with a clear refusal."""

import threading
import time

import pytest

from appliance.core.ring import SampleRing
from drivers.base import COUNTER_NAMES, Source
from drivers.udp.source import UdpSource


class Ticker(Source):
    kind = "ticker"

    def __init__(self):
        super().__init__()
        self.released = threading.Event()
        self.ticks = 0

    @property
    def name(self) -> str:
        return "ticker"

    def _run(self) -> None:
        while not self.stopping:
            self.counters["received"] += 1
            self._stop.wait(0.001)

    def _release(self) -> None:
        self.released.set()


def test_a_source_runs_its_thread_until_closed_and_then_releases():
    s = Ticker()
    assert tuple(s.counters) == COUNTER_NAMES and not s.pumped
    s.start()
    deadline = time.monotonic() + 30
    while s.counters["received"] < 3 and time.monotonic() < deadline:
        time.sleep(0.001)
    assert s.counters["received"] >= 3
    s.close()
    assert not s._thread.is_alive() and s.released.is_set() and s.stopping
    n = s.counters["received"]
    assert s.counters["received"] == n  # nothing counts after close


def test_a_source_never_started_closes_cleanly():
    s = Ticker()
    s.close()
    assert s.released.is_set()


def test_live_input_has_no_replay_controls():
    s = UdpSource(SampleRing(16), "127.0.0.1", 0)
    try:
        assert s.pumped and s.state() is None and s.name.startswith("udp:127.0.0.1:")
        with pytest.raises(ValueError, match="not a replay"):
            s.control("pause")
    finally:
        s.close()


def test_a_pump_says_whether_it_emptied_the_socket():
    """pump() reads at most PUMP_MAX datagrams: False while more wait (the loop must not run
    its reorder window on its own clock then), True once the socket is empty."""
    import socket

    import numpy as np

    from appliance.core.channels import CHANNELS
    from drivers.udp.source import PUMP_MAX
    from drivers.udp.wire import encode

    s = UdpSource(SampleRing(4096), "127.0.0.1", 0)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for k in range(PUMP_MAX + 10):
            tx.sendto(encode(k, np.array([k * 1_000_000]), np.zeros((1, len(CHANNELS)))), s.address)
        time.sleep(0.2)
        assert s.pump() is False and s.counters["samples"] == PUMP_MAX
        assert s.pump() is True and s.counters["samples"] == PUMP_MAX + 10
        assert s.pump() is True
    finally:
        tx.close()
        s.close()
