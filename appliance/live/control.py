"""The control socket: a Unix stream socket speaking length-prefixed msgpack
(appliance.core.framing; the messages: appliance.core.messages).

Clients send commands, maps with ``cmd`` and an optional ``id``; every command gets one reply
``{"type": "reply", "id": ..., "cmd": ..., "ok": bool, "error": str?, ...}``. ``subscribe``
starts a stream of ``{"type": "snapshot", ...}`` maps at the asked rate (at most
``max_hz``). The handler (the runtime) builds snapshots and carries out commands; the server
only moves frames, on its own thread, so a slow or broken client never reaches the loop. A
command whose work takes long (set_observer: a build that may compile for minutes) comes back
from the handler as a Future; its reply is sent when it is done, and the socket serves every
client meanwhile.

Limits, so that no client can take the socket from the others: at most MAX_CLIENTS at once
(one more is told so and closed); near the process's file limit the listening socket rests
for ACCEPT_REST_S instead of spinning on a failing accept; each client may send
COMMANDS_PER_S commands a second (a burst of twice that; more are refused with a reply), and
one that does not read its replies is dropped past MAX_UNREAD bytes. Commands that change the
appliance are logged with the sender's process and user (SO_PEERCRED).
"""

from __future__ import annotations

import errno
import logging
import os
import selectors
import socket
import struct
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from pathlib import Path

from appliance.core.errors import DriverError
from appliance.core.framing import FrameError, FrameReader, pack
from appliance.core.messages import COMMANDS, Snapshot
from appliance.core.ratelimit import TokenBucket

log = logging.getLogger("boomstate.control")

MAX_PENDING = 1 << 18  # a client this far behind misses snapshots until it catches up
MAX_UNREAD = 1 << 20  # a client this far behind on its replies is dropped
MAX_CLIENTS = 64
ACCEPT_REST_S = 0.5
COMMANDS_PER_S = 50.0
#: commands that only read: not logged with their sender
READ_ONLY = ("subscribe", "unsubscribe", "snapshot", "status")
#: bytes read from one client a turn: a client that floods the socket gets a turn's work
#: like any other (at 64 kB a turn, hundreds of frames, a fuzzing client kept a new one
#: waiting 70 ms), its frames wait in the socket meanwhile
READ_BYTES = 1 << 12
#: a snapshot built this recently is sent again rather than built anew (5 ms)
SNAPSHOT_REUSE_NS = 5_000_000


class _Client:
    def __init__(self, sock: socket.socket):
        self.sock = sock
        self.reader = FrameReader()
        self.out = bytearray()
        self.period_ns = 0  # 0: not subscribed
        self.due_ns = 0
        self.rate = TokenBucket(COMMANDS_PER_S, 2 * COMMANDS_PER_S)
        self.peer = _peer(sock)


def _peer(sock: socket.socket) -> str:
    """'pid P uid U' of the process at the other end (Linux), or '' where not known."""
    try:
        pid, uid, _ = struct.unpack("3i", sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED,
                                                          struct.calcsize("3i")))
    except (OSError, AttributeError, struct.error):
        return ""
    return f"pid {pid} uid {uid}"


class ControlServer:
    """Serves ``path``; ``snapshot()`` -> Snapshot, ``command(msg)`` -> dict of reply fields (may
    raise ValueError with a message for the client)."""

    def __init__(self, path: str | Path, snapshot: Callable[[], Snapshot],
                 command: Callable[[dict], dict], max_hz: float = 40.0):
        self.path = str(path)
        self.snapshot, self.command = snapshot, command
        self.min_period_ns = int(1e9 / max_hz)
        self.clients: dict[int, _Client] = {}
        self.dropped_snapshots = 0
        #: (client, reply so far, Future of its fields): commands answered when done
        self.pending: list[tuple[_Client, dict, Future]] = []
        self.refused = {"clients": 0, "rate": 0, "unread": 0}
        self._rest_until = 0.0  # the listening socket rests until then (file limit reached)
        self._next_publish = 0  # subscribers' snapshots are built no sooner than this
        self._wire: tuple[int, dict] | None = None  # (built at, a snapshot as sent)
        self.sock = self._bind()
        self.sel = selectors.DefaultSelector()
        self.sel.register(self.sock, selectors.EVENT_READ)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="control", daemon=True)

    def _bind(self) -> socket.socket:
        p = Path(self.path)
        if p.exists() or p.is_symlink():
            probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            try:
                probe.connect(self.path)
            except OSError:
                p.unlink()  # a stale socket from a process that is gone
            else:
                raise DriverError(f"control socket {self.path} is in use by a running appliance")
            finally:
                probe.close()
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
            s.bind(self.path)
            os.chmod(self.path, 0o660)  # the owner and its group (the TUI's users) may attach
            s.listen(MAX_CLIENTS)
        except OSError as e:
            s.close()
            raise DriverError(f"control socket {self.path}: {e.strerror}") from e
        s.setblocking(False)
        return s

    def start(self) -> None:
        self._thread.start()

    def alive(self) -> bool:
        return self._thread.is_alive()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        for c in list(self.clients.values()):
            self._drop(c)
        self.sel.close()
        self.sock.close()
        try:
            os.unlink(self.path)
        except OSError:
            pass

    def _run(self) -> None:
        while not self._stop.is_set():
            if self._rest_until and time.monotonic() >= self._rest_until:
                self._rest_until = 0.0
                self.sel.register(self.sock, selectors.EVENT_READ)
            now = time.monotonic_ns()
            due = [c.due_ns for c in self.clients.values() if c.period_ns]
            timeout = min(max((max(min(due), self._next_publish) - now) / 1e9, 0.0), 0.1) \
                if due else 0.1
            if self.pending:
                timeout = min(timeout, 0.02)
            for key, mask in self.sel.select(timeout):
                if key.fileobj is self.sock:
                    self._accept()
                    continue
                c = self.clients.get(key.fd)
                if c is None:
                    continue
                if mask & selectors.EVENT_READ:
                    self._read(c)
                if mask & selectors.EVENT_WRITE and c.sock.fileno() in self.clients:
                    self._write(c)
            self._finish()
            self._publish()

    def _accept(self) -> None:
        """Every connection waiting (a burst of them must not overflow the backlog)."""
        for _ in range(MAX_CLIENTS):
            try:
                s, _ = self.sock.accept()
            except BlockingIOError:
                return
            except OSError as e:
                if e.errno in (errno.EMFILE, errno.ENFILE, errno.ENOBUFS, errno.ENOMEM):
                    # the connection stays queued and the socket readable: rest instead of
                    # spinning on it
                    self.sel.unregister(self.sock)
                    self._rest_until = time.monotonic() + ACCEPT_REST_S
                    log.warning("control socket: cannot accept (%s); resting %.1f s",
                                e.strerror, ACCEPT_REST_S)
                return
            self._admit(s)

    def _admit(self, s: socket.socket) -> None:
        if len(self.clients) >= MAX_CLIENTS:
            self.refused["clients"] += 1
            try:
                s.setblocking(False)
                s.send(pack({"type": "error", "error": f"too many clients (at most "
                                                       f"{MAX_CLIENTS})"}))
            except OSError:
                pass
            s.close()
            return
        s.setblocking(False)
        c = _Client(s)
        self.clients[s.fileno()] = c
        self.sel.register(s, selectors.EVENT_READ)

    def _drop(self, c: _Client) -> None:
        fd = c.sock.fileno()
        self.clients.pop(fd, None)
        try:
            self.sel.unregister(c.sock)
        except (KeyError, ValueError):
            pass
        c.sock.close()

    def _read(self, c: _Client) -> None:
        try:
            data = c.sock.recv(READ_BYTES)
        except OSError as e:
            if e.errno in (errno.EAGAIN, errno.EWOULDBLOCK):
                return
            data = b""
        if not data:
            self._drop(c)
            return
        try:
            msgs = c.reader.feed(data)
        except FrameError as e:
            self._queue(c, {"type": "error", "error": str(e)})
            self._write(c)
            self._drop(c)
            return
        for m in msgs:
            if c.sock.fileno() not in self.clients:
                return  # dropped while answering (it does not read its replies)
            answer = self._answer(c, m)
            if answer is not None:  # else it comes when its work is done (_finish)
                self._queue(c, answer)

    def _finish(self) -> None:
        """The replies of commands whose work went on elsewhere (command() gave a Future),
        to their clients if these are still there."""
        if not self.pending:
            return
        waiting = []
        for c, reply, fut in self.pending:  # one look at each: one done meanwhile waits a turn
            if not fut.done():
                waiting.append((c, reply, fut))
            elif self.clients.get(c.sock.fileno()) is c:  # else it went away meanwhile
                e = fut.exception()
                self._queue(c, {**reply, "ok": True, **fut.result()} if e is None
                            else _failed(reply, e))
        self.pending = waiting

    def _answer(self, c: _Client, m: dict) -> dict | None:
        cmd = m.get("cmd")
        reply = {"type": "reply", "id": m.get("id"), "cmd": cmd}
        if not c.rate.allow():
            self.refused["rate"] += 1
            return {**reply, "ok": False, "error": f"rate limited: at most "
                                                   f"{COMMANDS_PER_S:g} commands a second"}
        if isinstance(cmd, str) and cmd in COMMANDS and cmd not in READ_ONLY:
            # what may change the appliance, with who sent it; not every unknown command (a
            # fuzzing or broken client would fill the journal with them: they are refused)
            log.info("control: %r from %s", cmd, c.peer or "an unknown peer")
        try:
            if cmd == "subscribe":
                hz = m.get("rate_hz", 20.0)
                if type(hz) not in (int, float) or not hz > 0:
                    raise ValueError("rate_hz must be a number > 0")
                c.period_ns = max(int(1e9 / hz), self.min_period_ns)
                c.due_ns = time.monotonic_ns()
                return {**reply, "ok": True, "rate_hz": 1e9 / c.period_ns}
            if cmd == "unsubscribe":
                c.period_ns = 0
                return {**reply, "ok": True}
            if cmd == "snapshot":
                return {**reply, "ok": True, "snapshot": self._snapshot_wire()}
            result = self.command(m)
            if isinstance(result, Future):
                self.pending.append((c, reply, result))
                return None
            return {**reply, "ok": True, **result}
        except Exception as e:  # noqa: BLE001 (a fault in a handler must not end the server)
            return _failed(reply, e)

    def _publish(self) -> None:
        """A snapshot to every subscriber that is due: built once for all of them, and at
        most once each min_period (so many subscribers cost what one at max_hz does)."""
        now = time.monotonic_ns()
        if now < self._next_publish:
            return
        due = [c for c in self.clients.values() if c.period_ns and c.due_ns <= now]
        if not due:
            return
        self._next_publish = now + self.min_period_ns
        frame = pack(self._snapshot_wire())
        for c in due:
            c.due_ns = max(c.due_ns + c.period_ns, now)
            if len(c.out) > MAX_PENDING:
                self.dropped_snapshots += 1
                continue
            c.out += frame
            self._write(c)

    def _snapshot_wire(self) -> dict:
        """The snapshot as sent; one built less than SNAPSHOT_REUSE_NS ago is sent again (a
        client asking as fast as its rate limit allows, or many of them, cost one build)."""
        now = time.monotonic_ns()
        if self._wire is None or now - self._wire[0] >= SNAPSHOT_REUSE_NS:
            self._wire = (now, self.snapshot().to_wire())
        return self._wire[1]

    def _queue(self, c: _Client, msg: dict) -> None:
        if len(c.out) > MAX_UNREAD:  # it sends and never reads
            self.refused["unread"] += 1
            self._drop(c)
            return
        c.out += pack(msg)
        self._write(c)

    def _write(self, c: _Client) -> None:
        if not c.out:
            return
        try:
            n = c.sock.send(c.out)
        except BlockingIOError:
            n = 0
        except OSError:
            self._drop(c)
            return
        del c.out[:n]
        try:
            self.sel.modify(c.sock, selectors.EVENT_READ | (selectors.EVENT_WRITE if c.out
                                                              else 0))
        except (KeyError, ValueError):
            pass


def _failed(reply: dict, e: BaseException) -> dict:
    """The reply to a command that failed: its message for a bad command (ValueError,
    TypeError, KeyError), else an internal error, logged with its traceback."""
    if isinstance(e, ValueError | TypeError | KeyError):
        return {**reply, "ok": False, "error": str(e)}
    log.error("control: %r failed", str(reply["cmd"])[:40], exc_info=e)
    return {**reply, "ok": False, "error": f"internal error: {type(e).__name__}: {e}"}
