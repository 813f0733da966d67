"""Length-prefixed msgpack frames on a stream socket (the control socket's framing).

A frame is a 4-byte big-endian length followed by that many bytes of one msgpack map. Frames
over MAX_FRAME bytes are a protocol error: the connection is closed.
"""

from __future__ import annotations

import os
import socket
import struct
import time

import msgpack

MAX_FRAME = 1 << 20
HEADER = struct.Struct(">I")


class FrameError(ValueError):
    """A frame that breaks the protocol (too long, not a msgpack map)."""


def pack(msg: dict) -> bytes:
    body = msgpack.packb(msg, use_bin_type=True)
    return HEADER.pack(len(body)) + body


class FrameReader:
    """Collects bytes as they come and yields the complete frames' maps."""

    def __init__(self):
        self.buf = bytearray()

    def feed(self, data: bytes) -> list[dict]:
        self.buf += data
        out = []
        while len(self.buf) >= HEADER.size:
            (n,) = HEADER.unpack_from(self.buf)
            if n > MAX_FRAME:
                raise FrameError(f"frame of {n} bytes is over the {MAX_FRAME} byte limit")
            if len(self.buf) < HEADER.size + n:
                break
            body = bytes(self.buf[HEADER.size:HEADER.size + n])
            del self.buf[:HEADER.size + n]
            try:
                msg = msgpack.unpackb(body, raw=False)
            except (ValueError, msgpack.ExtraData, msgpack.FormatError,
                    msgpack.StackError) as e:
                raise FrameError(f"not a msgpack frame: {e}") from None
            if not isinstance(msg, dict):
                raise FrameError("a frame must hold a map")
            out.append(msg)
        return out


class ControlClient:
    """A blocking client of the control socket: ``request`` sends a command and waits for its
    reply (snapshots that arrive meanwhile are kept in ``snapshots``)."""

    def __init__(self, path: str, timeout: float = 5.0):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.settimeout(timeout)
        try:
            self.sock.connect(path)
        except OSError:
            self.sock.close()  # nothing listens there: leave no socket behind
            raise
        self.reader = FrameReader()
        self.pending: list[dict] = []
        self.snapshots: list[dict] = []
        self._id = 0

    @classmethod
    def when_up(cls, path: str, proc=None, timeout: float = 300.0) -> ControlClient:
        """Connect as soon as an appliance starting up opens ``path``; ConnectionError when
        its process ``proc`` exits first, TimeoutError after ``timeout`` seconds."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            if proc is not None and proc.poll() is not None:
                raise ConnectionError(f"the appliance exited (code {proc.returncode}) before "
                                      f"it opened {path}")
            if os.path.exists(path):
                try:
                    return cls(path)
                except OSError:
                    pass  # bound but not listening yet, or a stale file
            time.sleep(0.05)
        raise TimeoutError(f"no appliance opened {path} within {timeout:.0f} s")

    def send(self, msg: dict) -> None:
        self.sock.sendall(pack(msg))

    def receive(self) -> dict:
        """The next message (reply or snapshot)."""
        while not self.pending:
            data = self.sock.recv(1 << 16)
            if not data:
                raise ConnectionError("the appliance closed the control socket")
            self.pending += self.reader.feed(data)
        return self.pending.pop(0)

    def request(self, cmd: str, **args) -> dict:
        self._id += 1
        self.send({"cmd": cmd, "id": self._id, **args})
        while True:
            msg = self.receive()
            if msg.get("type") == "reply" and msg.get("id") == self._id:
                return msg
            if msg.get("type") == "snapshot":
                self.snapshots.append(msg)

    def next_snapshot(self) -> dict:
        if self.snapshots:
            return self.snapshots.pop(0)
        while True:
            msg = self.receive()
            if msg.get("type") == "snapshot":
                return msg

    def close(self) -> None:
        self.sock.close()
