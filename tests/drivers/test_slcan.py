"""The buffered slcan reader: the same messages as python-can's own reader from the same bytes
on a pseudo-terminal, whatever pieces they arrive in; and a second of a crane's frames whole."""

import os
import tty

import pytest
from can.interfaces.slcan import slcanBus

from drivers.canbus.slcan import BufferedSlcanBus


@pytest.fixture
def adapter():
    master, slave = os.openpty()
    tty.setraw(slave)
    yield master, os.ttyname(slave)
    for fd in (master, slave):
        try:
            os.close(fd)
        except OSError:
            pass


def frames(n):
    return [f"t{0x100 + k % 3:03X}8{(k * 2654435761) & 0xFFFFFFFFFFFFFFFF:016X}\r".encode()
            for k in range(n)]


def read_all(bus, n, timeout=2.0):
    got = []
    while len(got) < n:
        m = bus.recv(timeout)
        if m is None:
            break
        got.append((m.arbitration_id, bytes(m.data), m.is_error_frame))
    return got


@pytest.mark.parametrize("kind", [slcanBus, BufferedSlcanBus])
def test_pieces_of_lines_and_a_bell_read_as_python_cans_own_reader_reads_them(adapter, kind):
    master, path = adapter
    bus = kind(channel=path, bitrate=1_000_000, sleep_after_open=0)
    try:
        os.read(master, 4096)  # what the bus told its adapter when it opened
        stream = b"".join(frames(6))
        os.write(master, stream[:7])  # half a frame, then the rest with a bell between
        os.write(master, stream[7:44] + b"\a" + stream[44:])
        got = read_all(bus, 6)
    finally:
        bus.shutdown()
    assert [g[0] for g in got] == [0x100, 0x101, 0x102, 0x100, 0x101, 0x102]
    assert got[0][1] == bytes.fromhex(frames(1)[0][5:21].decode())


def test_a_second_of_a_1khz_crane_arrives_whole(adapter):
    """3,000 frames written as fast as the terminal takes them: every one read, in order,
    none an error (what it saves against python-can's reader shows in `bench --faults`)."""
    master, path = adapter
    bus = BufferedSlcanBus(channel=path, bitrate=1_000_000, sleep_after_open=0)
    try:
        os.read(master, 4096)
        data = b"".join(frames(3000))
        os.set_blocking(master, True)
        import threading

        w = threading.Thread(target=lambda: os.write(master, data))
        w.start()
        got = read_all(bus, 3000)
        w.join()
    finally:
        bus.shutdown()
    assert len(got) == 3000
    assert [g[0] for g in got] == [0x100 + k % 3 for k in range(3000)]
    assert not any(g[2] for g in got)
