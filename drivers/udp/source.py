"""The UDP source: msgpack datagrams (drivers.udp.wire) from the crane into a sample ring."""

from __future__ import annotations

import errno
import socket
import time
from collections.abc import Callable

import numpy as np

from appliance.core.errors import DriverError
from appliance.core.ring import NCH, SampleRing
from drivers.base import SequenceTracker, Source, new_counters
from drivers.udp.allow import SenderFilter
from drivers.udp.auth import TAG_BYTES, verify
from drivers.udp.wire import MAX_BATCH, MAX_DATAGRAM, WireError, decode

#: called with (receive time ns, datagram bytes, sender address) for every datagram
RawSink = Callable[[int, bytes, str], None]
#: datagrams read per pump() at most, so a flood cannot keep the consumer from its samples
PUMP_MAX = 256


def parse_address(text: str, default_host: str = "127.0.0.1") -> tuple[str, int]:
    """'HOST:PORT', ':PORT' or 'PORT' -> (host, port); raises ValueError naming the problem."""
    host, _, port = text.rpartition(":")
    host = host.strip("[]") or default_host
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"{text!r} is not HOST:PORT") from None
    if not 0 <= p <= 65535:
        raise ValueError(f"port {p} is not in 0..65535")
    return host, p


class UdpDecoder:
    """Datagrams -> samples into ``ring``: the decoding, counting and sequence bookkeeping of
    the UDP source without its socket (a replay feeds recorded datagrams through it).

    ``allow``: sender addresses and networks accepted (None: any; drivers.udp.allow).
    ``raw_sink`` sees every datagram of an accepted sender as it arrived (the recorder).
    ``key``: datagrams must carry an HMAC tag that verifies with it (drivers.udp.auth);
    ``tagged`` without a key: they carry one, already verified (a replay of a recording),
    which is cut off unread. Counters: see drivers.base.new_counters.
    """

    def __init__(self, ring: SampleRing, allow: list[str] | None = None,
                 raw_sink: RawSink | None = None, key: bytes | None = None,
                 tagged: bool = False):
        self.ring, self.raw_sink = ring, raw_sink
        self.key, self.tagged = key, tagged
        self.allow = SenderFilter(allow) if allow else None
        self.counters = new_counters()
        self.tracker = SequenceTracker()
        self.last_error = ""
        self._t = np.zeros(MAX_BATCH, np.int64)
        self._v = np.full((MAX_BATCH, NCH), np.nan)

    def handle(self, recv_ns: int, data: bytes, sender: str) -> None:
        """One datagram: count it, record it, decode it into the ring (or count why not)."""
        c = self.counters
        c["received"] += 1
        if self.allow is not None and not self.allow.allowed(sender):
            # counted only: a flood from a sender not allowed must cost neither the recorder
            # nor the disk (nor, replayed, anything: it never decoded)
            c["rejected"] += 1
            return
        body = data
        if self.key is not None:
            body = verify(self.key, data)
            if body is None:  # not from a holder of the key: counted only, as above
                c["rejected"] += 1
                self.last_error = "a datagram failed its authentication (udp_key)"
                return
        elif self.tagged:
            body = data[:-TAG_BYTES]
        if self.raw_sink is not None:
            self.raw_sink(recv_ns, data, sender)
        try:
            seq, k, bad = decode(body, self._t, self._v)
        except WireError as e:
            c["malformed"] += 1
            self.last_error = str(e)
            return
        c["bad_values"] += bad
        c["samples"] += k
        for j in range(k):
            if self.tracker.check(seq + j, c) and not self.ring.push(
                    recv_ns, int(self._t[j]), seq + j, self._v[j]):
                c["overflows"] += 1


class UdpSource(UdpDecoder, Source):
    """Binds ``host:port`` and decodes every datagram into ``ring``: on its own thread after
    ``start()``, or on the consumer's thread through ``pump()``."""

    kind = "udp"
    pumped = True

    def __init__(self, ring: SampleRing, host: str = "127.0.0.1", port: int = 9870,
                 allow: list[str] | None = None, raw_sink: RawSink | None = None,
                 key: bytes | None = None):
        UdpDecoder.__init__(self, ring, allow, raw_sink, key)
        Source.__init__(self, self.counters)
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
            self.sock.bind((host, port))
        except OSError as e:
            self.sock.close()
            raise DriverError(f"udp: cannot bind {host}:{port}: {e.strerror}") from e
        self.sock.settimeout(0.2)
        self.address = self.sock.getsockname()[:2]
        self._buf = bytearray(MAX_DATAGRAM + 1)
        self._view = memoryview(self._buf)

    @property
    def name(self) -> str:
        return f"udp:{self.address[0]}:{self.address[1]}"

    def _run(self) -> None:
        buf = bytearray(MAX_DATAGRAM + 1)
        view = memoryview(buf)
        while not self.stopping:
            try:
                n, peer = self.sock.recvfrom_into(buf)
            except TimeoutError:
                continue
            except OSError as e:
                if self.stopping or e.errno == errno.EBADF:
                    return
                self.last_error = str(e)
                continue
            now = time.monotonic_ns()
            self.handle(now, bytes(view[:n]), peer[0])

    def fileno(self) -> int:
        return self.sock.fileno()

    def pump(self) -> bool:
        """Read every datagram waiting in the socket, without blocking (for a consumer that
        reads the source on its own thread instead of start()). True when the socket was
        emptied (all that came before the call is in the ring), False when PUMP_MAX stopped
        it: the consumer's reorder window then must not run on its own clock."""
        if self.sock.fileno() < 0:  # closed
            return True
        if self.sock.gettimeout() != 0.0:
            self.sock.setblocking(False)
        for _ in range(PUMP_MAX):
            try:
                k, peer = self.sock.recvfrom_into(self._buf)
            except (BlockingIOError, InterruptedError):
                return True
            except OSError as e:
                self.last_error = str(e)
                return True
            self.handle(time.monotonic_ns(), bytes(self._view[:k]), peer[0])
        return False

    def _release(self) -> None:
        self.sock.close()
