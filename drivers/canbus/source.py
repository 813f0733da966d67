"""The CAN source: python-can frames, grouped by their cycle counter into samples.

A cycle's frames (drivers/canbus/crane.dbc: positions, gyros, pressures) carry the same 8-bit
counter. A sample leaves as soon as its cycle is complete; a frame of a newer cycle, or
silence for the cycle timeout (two periods by default), closes an incomplete one, whose
missing channels are absent (counted as ``incomplete``): a lost frame never stalls the
stream. The counter is unwrapped into a sequence number with the frames' arrival times'
help (the nearest number with that residue to where the clock says the sender should be),
and the sensor time is sequence x period. The arrival time is the frame's own timestamp
(the kernel's, for SocketCAN), not when this process read it: frames queued while the reader
stalled come out in a burst, and a 300 ms stall read as 300 periods would have shifted every
later sample by 256.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable

import can
import numpy as np

from appliance.core.errors import DriverError
from appliance.core.ring import NCH, SampleRing
from drivers.base import SequenceTracker, Source
from drivers.canbus.layout import CanLayout, load_layout

log = logging.getLogger("boomstate.can")

RawCanSink = Callable[[int, int, bytes, int], None]  # recv_ns, id, data, arrival_ns (0: none)


def frame_filters(layout: CanLayout) -> list[dict]:
    """python-can filters that pass the layout's frames alone (standard 11-bit ids, as the
    DBC and the sender use). On SocketCAN they are set in the kernel (CAN_RAW_FILTER): the
    rest of a shared bus's traffic never wakes the reader."""
    return [{"can_id": fid, "can_mask": 0x7FF, "extended": False} for fid in sorted(layout.frames)]


def open_bus(interface: str, channel: str, bitrate: int | None = None, **kw) -> can.BusABC:
    try:
        if interface == "virtual":
            return can.Bus(interface="virtual", channel=channel, receive_own_messages=False, **kw)
        if interface == "slcan":  # python-can's own reads a byte a call: too slow at 1 kHz
            from drivers.canbus.slcan import BufferedSlcanBus

            return BufferedSlcanBus(channel=channel, bitrate=bitrate, **kw)
        return can.Bus(interface=interface, channel=channel, bitrate=bitrate, **kw)
    except (can.CanError, OSError, ValueError, ImportError) as e:
        raise DriverError(f"can: cannot open {interface}:{channel}: {e}") from e


class CycleAssembler:
    """Frames -> samples (pure bookkeeping, no I/O: the source and tests drive it)."""

    def __init__(self, layout: CanLayout, ring: SampleRing, counters: dict[str, int],
                 period_ns: int = 1_000_000, timeout_ns: int | None = None):
        self.layout, self.ring, self.counters = layout, ring, counters
        self.period_ns = period_ns
        self.timeout_ns = 2 * period_ns if timeout_ns is None else timeout_ns
        self.want = {fid for fid in layout.frames}
        self.tracker = SequenceTracker()
        self.values = np.full(NCH, np.nan)
        self.have: set[int] = set()
        self.counter = self.closed = -1
        self.recv_ns = self.arrival_ns = 0
        self.last_seq, self.last_arrival = -1, 0

    def frame(self, recv_ns: int, frame_id: int, data: bytes,
              arrival_ns: int | None = None) -> None:
        """One frame read at recv_ns (this process's monotonic clock: the sample's receipt);
        arrival_ns is when it reached the bus interface (any clock; None: recv_ns), from
        which the counter is unwrapped."""
        arrival_ns = recv_ns if arrival_ns is None else arrival_ns
        c = self.counters
        c["received"] += 1
        try:
            got = self.layout.decode(frame_id, data)
        except ValueError:
            c["malformed"] += 1
            return
        if got is None:
            c["unknown"] += 1
            return
        counter, values = got
        if counter != self.counter:
            if not self.have and counter == self.closed:
                c["late"] += 1  # a frame of the cycle just sent on (repeated, or too late)
                return
            self.close()
            self.counter, self.recv_ns = counter, recv_ns
            self.arrival_ns = arrival_ns
        elif frame_id in self.have:
            c["duplicates"] += 1  # the same frame twice in one cycle: the first one counts
            return
        for ch, v in values:
            if math.isfinite(v):
                self.values[ch] = v
        self.have.add(frame_id)
        self.recv_ns = recv_ns  # the sample is available when its last frame arrived
        self.arrival_ns = arrival_ns
        if self.have >= self.want:
            self.close()

    def idle(self, now_ns: int) -> None:
        """Called when no frame came for a while: close a cycle that waited ``timeout_ns``
        (two periods by default) since its last frame."""
        if self.have and now_ns - self.recv_ns > self.timeout_ns:
            self.close()

    def close(self) -> None:
        if not self.have:
            return
        c = self.counters
        if not self.have >= self.want:
            c["incomplete"] += 1
        seq = self._unwrap(self.counter, self.arrival_ns)
        c["samples"] += 1
        if self.tracker.check(seq, c) and not self.ring.push(
                self.recv_ns, seq * self.period_ns, seq, self.values):
            c["overflows"] += 1
        self.values[:] = np.nan
        self.have.clear()
        self.closed, self.counter = self.counter, -1

    def _unwrap(self, counter: int, arrival_ns: int) -> int:
        if self.last_seq < 0:
            seq = counter
        else:
            ahead = round((arrival_ns - self.last_arrival) / self.period_ns)
            guess = self.last_seq + ahead
            seq = guess + ((counter - guess + 128) % 256) - 128
        if seq > self.last_seq:
            self.last_seq, self.last_arrival = seq, arrival_ns
        return max(seq, 0)


#: read errors in a row (or one bus-off error frame) after which the bus is closed and opened
#: again; the tries back off from REOPEN_FIRST_S to REOPEN_MAX_S
REOPEN_AFTER = 20
REOPEN_FIRST_S, REOPEN_MAX_S = 0.2, 5.0
#: the bus-off bit of a SocketCAN error frame's id (linux/can/error.h CAN_ERR_BUSOFF)
CAN_ERR_BUSOFF = 0x40


class CanSource(Source):
    """Reads ``interface:channel`` with python-can on its own thread into ``ring``.

    A bus that keeps failing (REOPEN_AFTER read errors in a row: an adapter unplugged) or
    reports bus-off is closed and opened again, with back-off, until it works or the source
    is closed: the appliance comes back by itself when the adapter does, instead of retrying
    a dead handle for ever (``reopens`` counts the reopenings, ``last_error`` says why).
    """

    kind = "can"

    def __init__(self, ring: SampleRing, interface: str, channel: str, bitrate: int = 1_000_000,
                 dbc: str | None = None, period_ns: int = 1_000_000,
                 raw_sink: RawCanSink | None = None, bus: can.BusABC | None = None,
                 cycle_timeout_ns: int | None = None):
        super().__init__()
        self.layout = load_layout(dbc)
        self.ring, self.raw_sink = ring, raw_sink
        self.interface, self.channel = interface, channel
        filters = frame_filters(self.layout)
        self.bus = bus or open_bus(interface, channel, bitrate, can_filters=filters)
        #: how a new handle is made (None: a bus handed in cannot be reopened)
        self.opener = (lambda: open_bus(interface, channel, bitrate, can_filters=filters)) \
            if bus is None else None
        self.reopens = 0
        self._errors_in_row = 0
        self._backoff = REOPEN_FIRST_S
        self.assembler = CycleAssembler(self.layout, ring, self.counters, period_ns,
                                        cycle_timeout_ns)

    @property
    def name(self) -> str:
        return f"can:{self.interface}:{self.channel}"

    def _run(self) -> None:
        wait = self.assembler.timeout_ns / 1e9
        while not self.stopping:
            try:
                msg = self.bus.recv(timeout=wait)
            except (can.CanError, OSError, ValueError) as e:
                self.last_error = str(e)
                self.counters["malformed"] += 1
                self._errors_in_row += 1
                if self._errors_in_row >= REOPEN_AFTER:
                    self._reopen(f"{REOPEN_AFTER} read errors in a row ({e})")
                else:
                    time.sleep(0.01)
                continue
            self._errors_in_row = 0
            now = time.monotonic_ns()
            if msg is None:
                self.assembler.idle(now)
                continue
            if msg.is_error_frame or msg.is_remote_frame:
                self.counters["received"] += 1
                self.counters["malformed"] += 1
                if msg.is_error_frame and msg.arbitration_id & CAN_ERR_BUSOFF:
                    self._reopen("the controller went bus-off")
                continue
            data = bytes(msg.data)
            # the interface's timestamp of the frame (0 where an interface gives none)
            arrival = int(msg.timestamp * 1e9) if msg.timestamp else 0
            if self.raw_sink is not None:
                self.raw_sink(now, msg.arbitration_id, data, arrival)
            self.assembler.frame(now, msg.arbitration_id, data, arrival or None)

    def _reopen(self, why: str) -> None:
        """Close the handle and open a new one, waiting the back-off first (the stop event
        ends the wait)."""
        self.last_error = f"can: {why}; reopening {self.interface}:{self.channel}"
        log.warning("%s", self.last_error)
        self._errors_in_row = 0
        if self.opener is None:  # nothing to reopen with: wait, and read on
            self._stop.wait(self._backoff)
            return
        try:
            self.bus.shutdown()
        except (can.CanError, OSError, ValueError):
            pass
        while not self.stopping:
            if self._stop.wait(self._backoff):
                return
            self._backoff = min(2 * self._backoff, REOPEN_MAX_S)
            try:
                self.bus = self.opener()
            except DriverError as e:
                self.last_error = str(e)
                continue
            self.reopens += 1
            self._backoff = REOPEN_FIRST_S
            log.info("can: %s:%s open again", self.interface, self.channel)
            return

    def _release(self) -> None:
        self.assembler.close()
        try:
            self.bus.shutdown()
        except (can.CanError, OSError) as e:  # the adapter is gone already (unplugged)
            self.last_error = str(e)


def can_sender(target: str, rate_hz: float, bus: can.BusABC | None = None):
    """(send, close, description) for the player: one cycle's frames per sample."""
    iface, _, channel = target.partition(":")
    if not channel:
        raise DriverError(f"--can: {target!r} is not INTERFACE:CHANNEL")
    layout = load_layout()
    bus = bus or open_bus(iface, channel, 1_000_000)
    ids = sorted(layout.frames)

    def send(seq: int, t_ns: np.ndarray, values: np.ndarray) -> None:
        for k in range(len(t_ns)):
            for fid in ids:
                data = layout.encode(fid, (seq + k) & 0xFF, values[k])
                try:
                    bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
                except can.CanError:
                    pass  # a full transmit queue loses the frame, as on a real bus

    return send, bus.shutdown, f"can {iface}:{channel} ({len(ids)} frames per cycle)"
