"""The CAN path: the compiled DBC layout against cantools, and cycles into samples."""

import math
import time

import can
import cantools
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from appliance.core.channels import CHANNELS
from appliance.core.errors import ConfigError
from appliance.core.ring import SampleRing
from drivers.base import new_counters
from drivers.canbus.layout import load_layout
from drivers.canbus.source import CanSource, CycleAssembler, can_sender, frame_filters
from tests.files import edited_copy

DBC = __import__("pathlib").Path(__file__).resolve().parents[2] / "drivers" / "canbus" / "crane.dbc"
LAYOUT = load_layout()
DB = cantools.database.load_file(str(DBC))


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(sorted(LAYOUT.frames)), st.binary(min_size=8, max_size=8))
def test_the_compiled_layout_decodes_as_cantools_does(frame_id, data):
    n = LAYOUT.frames[frame_id].length
    counter, values = LAYOUT.decode(frame_id, data[:n])
    ref = DB.decode_message(frame_id, data[:n], decode_choices=False, scaling=True)
    assert counter == ref["counter"]
    for ch, v in values:
        assert v == ref[CHANNELS[ch]], CHANNELS[ch]  # the same arithmetic, to the bit


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1e7, 3e7), min_size=8, max_size=8), st.integers(0, 255))
def test_encoded_frames_decode_in_cantools_to_the_nearest_raw_step(vals, counter):
    for fid, f in LAYOUT.frames.items():
        data = LAYOUT.encode(fid, counter, vals)
        ref = DB.decode_message(fid, data, decode_choices=False)
        assert ref["counter"] == counter
        for s in f.signals:
            lo, hi = s.lo * s.scale + s.offset, s.hi * s.scale + s.offset
            want = min(max(vals[s.channel], lo), hi)
            assert abs(ref[CHANNELS[s.channel]] - want) <= s.scale / 2 * (1 + 1e-9)


def test_the_layout_fits_a_1_mbit_bus_at_1_khz_with_headroom():
    worst = 0
    for f in LAYOUT.frames.values():  # standard ids: 44 + 8n bits, 3 IFS, worst stuffing
        worst += 47 + 8 * f.length + (34 + 8 * f.length - 1) // 4
    assert worst * 1000 / 1e6 < 0.4


@pytest.mark.parametrize("old, new, problem", [
    ("0|8@1+ (1,0) [0|255] \"\" BOOMSTATE\n SG_ s1", "0|8@1+ (1,0) [0|255] \"\" BOOMSTATE\n"
     " SG_ zz", "not a channel name"),
    ("24|16@1- (0.000133231241,0)", "31|16@0- (0.000133231241,0)", "little-endian"),
    ("SG_ counter : 0|8@1+ (1,0) [0|255] \"\" BOOMSTATE\n SG_ gyro1",
     "SG_ gyro1", "no 'counter'"),
    ("BO_ 256", "BO_ nonsense", "not a valid DBC"),
])
def test_a_bad_dbc_names_the_problem(tmp_path, old, new, problem):
    with pytest.raises(ConfigError, match=problem):
        load_layout(edited_copy(DBC, tmp_path, old, new))


def assembler(n=256):
    ring = SampleRing(n)
    c = new_counters()
    return CycleAssembler(LAYOUT, ring, c), ring, c


def cycle_frames(counter, values):
    return [(fid, LAYOUT.encode(fid, counter, values)) for fid in sorted(LAYOUT.frames)]


VALS = [1.0, 1.5, 0.1, -0.2, 9e6, 3e6, 3e6, 4e6]


def test_a_complete_cycle_leaves_at_its_last_frame_and_the_counter_unwraps():
    a, ring, c = assembler(1024)
    for k in range(600):  # past two wraps of the 8-bit counter
        for fid, data in cycle_frames(k & 0xFF, VALS):
            a.frame(1_000_000 * k + 10, fid, data)
        assert len(ring) == k + 1  # out at once, nothing waits for the next cycle
    i = ring.slot(599)
    assert ring.seq[i] == 599 and ring.t_ns[i] == 599_000_000
    np.testing.assert_allclose(ring.values[i], VALS, atol=1e-4, rtol=1e-3)
    assert c["incomplete"] == 0 and c["samples"] == 600 and c["received"] == 1800


def test_a_lost_frame_gives_a_sample_with_those_channels_absent():
    a, ring, c = assembler()
    frames = cycle_frames(7, VALS)
    for fid, data in frames[:1] + frames[2:]:  # the gyro frame is lost
        a.frame(10, fid, data)
    a.frame(1_000_010, *cycle_frames(8, VALS)[0])  # the next cycle closes it
    assert len(ring) == 1 and c["incomplete"] == 1
    v = ring.values[ring.slot(0)]
    assert math.isnan(v[2]) and math.isnan(v[3]) and not np.isnan(v[[0, 1, 4, 5, 6, 7]]).any()
    a.idle(10_000_000)  # silence closes the pending cycle too
    assert len(ring) == 2 and c["incomplete"] == 2


def test_unknown_ids_short_frames_and_duplicates_are_counted():
    a, ring, c = assembler()
    a.frame(1, 0x7FF, b"\x00" * 8)
    a.frame(2, 0x100, b"\x00\x01")
    frames = cycle_frames(3, VALS)
    a.frame(3, *frames[0])
    a.frame(4, *frames[0])
    for fid, data in frames[1:]:
        a.frame(5, fid, data)
    a.frame(6, *frames[2])  # after the cycle left
    assert (c["unknown"], c["malformed"], c["duplicates"], c["late"]) == (1, 1, 1, 1)
    assert len(ring) == 1 and c["incomplete"] == 0


def test_a_long_gap_unwraps_by_the_receive_clock():
    a, ring, c = assembler()
    for k, t in ((5, 0), (6, 1_000_000), (6 + 1000, 1_001_000_000)):  # 1000 cycles lost
        for fid, data in cycle_frames(k & 0xFF, VALS):
            a.frame(t, fid, data)
    assert [int(ring.seq[ring.slot(i)]) for i in range(3)] == [5, 6, 1006]
    assert c["gaps"] == 999


def test_frames_read_late_in_a_burst_unwrap_by_their_own_arrival_time():
    """The reader stalled for 300 ms (the kernel queued the frames): read times jump by
    300 ms and then crowd together, the frames' own timestamps go on at 1 ms. Unwrapped by
    the read time, every sample after the stall was 256 periods off."""
    a, ring, c = assembler(1024)
    for k in range(600):
        arrival = 5_000_000_000 + 1_000_000 * k  # the interface's clock, its own epoch
        read = 1_000_000 * k if k < 200 else 1_000_000 * 200 + 300_000_000 + 10_000 * k
        for fid, data in cycle_frames(k & 0xFF, VALS):
            a.frame(read, fid, data, arrival)
    seqs = [int(ring.seq[ring.slot(i)]) for i in range(600)]
    assert seqs == list(range(600)) and c["gaps"] == 0
    assert ring.recv_ns[ring.slot(599)] == 1_000_000 * 200 + 300_000_000 + 10_000 * 599


def test_the_source_reads_the_virtual_bus_and_the_sender_writes_it():
    ring = SampleRing(256)
    raw = []
    # a generous cycle timeout: a sender thread descheduled mid-cycle on a busy machine
    # must not split a cycle here (on a bus a cycle's frames come within ~0.3 ms)
    src = CanSource(ring, "virtual", "test-can-source", raw_sink=lambda *r: raw.append(r),
                    cycle_timeout_ns=500_000_000)
    send, close, _ = can_sender("virtual:test-can-source", 1000.0)
    src.start()
    try:
        vals = np.array([VALS] * 50)
        send(0, np.arange(50) * 1_000_000, vals)
        t0 = time.monotonic()
        while len(ring) < 50 and time.monotonic() - t0 < 10.0:
            time.sleep(0.01)
    finally:
        close()
        src.close()
    assert len(ring) == 50 and len(raw) == 150, (src.counters, len(raw), src.last_error)
    assert src.counters["incomplete"] == 0
    assert [int(ring.seq[ring.slot(i)]) for i in range(50)] == list(range(50))


def test_frames_of_other_ids_are_filtered_out_before_the_reader():
    """A shared bus: another device's frames (ids not in the DBC) are filtered by the bus
    (in the kernel, on SocketCAN), so the source never reads them; the crane's still come."""
    import can

    ring = SampleRing(64)
    src = CanSource(ring, "virtual", "test-can-filter", cycle_timeout_ns=500_000_000)
    assert {f["can_id"] for f in frame_filters(LAYOUT)} == set(LAYOUT.frames)
    other = can.Bus(interface="virtual", channel="test-can-filter")
    src.start()
    try:
        for k in range(200):
            other.send(can.Message(arbitration_id=0x300 + k % 7, data=b"\x00" * 8,
                                   is_extended_id=False))
        for fid, data in cycle_frames(0, VALS):
            other.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        t0 = time.monotonic()
        while len(ring) < 1 and time.monotonic() - t0 < 10.0:
            time.sleep(0.01)
    finally:
        other.shutdown()
        src.close()
    assert len(ring) == 1
    assert src.counters["unknown"] == 0 and src.counters["received"] == 3


def test_a_bus_that_cannot_open_is_a_driver_error():
    from appliance.core.errors import DriverError

    with pytest.raises(DriverError, match="cannot open"):
        CanSource(SampleRing(16), "socketcan", "no-such-can9")


def test_error_frames_count_as_malformed():
    bus = can.Bus(interface="virtual", channel="test-can-err")
    tx = can.Bus(interface="virtual", channel="test-can-err")
    src = CanSource(SampleRing(16), "virtual", "test-can-err", bus=bus)
    src.start()
    try:
        tx.send(can.Message(is_error_frame=True))
        t0 = time.monotonic()
        while not src.counters["malformed"] and time.monotonic() - t0 < 10.0:
            time.sleep(0.01)
    finally:
        tx.shutdown()
        src.close()
    assert src.counters["malformed"] == 1


class _UnpluggedBus(can.BusABC):
    """A handle whose adapter is gone: every read fails (as a USB adapter pulled out)."""

    def __init__(self):
        super().__init__(channel="gone")
        self.closed = False

    def _recv_internal(self, timeout):
        raise can.CanOperationError("Network is down")

    def send(self, msg, timeout=None):
        raise can.CanOperationError("Network is down")

    def shutdown(self):
        self.closed = True
        super().shutdown()


@pytest.mark.parametrize("fault", ["read errors", "bus-off"])
def test_a_bus_that_fails_is_opened_again_and_the_samples_come_back(fault):
    """An unplugged adapter (reads failing) or a bus-off error frame: the source closes the
    handle, opens the bus again after its back-off, and reads the cycles sent after."""
    from drivers.canbus import source as can_source

    channel = f"test-can-reopen-{fault.replace(' ', '-')}"
    ring = SampleRing(256)
    first = _UnpluggedBus() if fault == "read errors" else can.Bus(interface="virtual",
                                                                    channel=channel)
    src = CanSource(ring, "virtual", channel, bus=first, cycle_timeout_ns=500_000_000)
    src.opener = lambda: can_source.open_bus("virtual", channel)
    tx = can.Bus(interface="virtual", channel=channel)
    send, close, _ = can_sender(f"virtual:{channel}", 1000.0)
    src.start()
    try:
        if fault == "bus-off":
            tx.send(can.Message(is_error_frame=True, arbitration_id=can_source.CAN_ERR_BUSOFF))
        t0 = time.monotonic()
        while src.reopens == 0 and time.monotonic() - t0 < 10.0:
            time.sleep(0.01)
        assert src.reopens == 1, src.last_error
        send(0, np.arange(20) * 1_000_000, np.array([VALS] * 20))
        while len(ring) < 20 and time.monotonic() - t0 < 10.0:
            time.sleep(0.01)
    finally:
        close()
        tx.shutdown()
        src.close()
    assert len(ring) == 20 and "reopening virtual:" in src.last_error
    assert fault != "read errors" or first.closed
