"""systemd's service notification protocol (sd_notify(3)): datagrams of ``KEY=VALUE`` lines to
the Unix socket named by $NOTIFY_SOCKET (a path, or ``@name`` in the abstract namespace).

Outside systemd (no $NOTIFY_SOCKET) every call does nothing. A failed send is counted, never
raised: the service must not die because its supervisor's socket hiccuped.
"""

from __future__ import annotations

import os
import socket


class Notifier:
    def __init__(self, environ: dict[str, str] | None = None):
        env = os.environ if environ is None else environ
        addr = env.get("NOTIFY_SOCKET", "")
        self.address = "\0" + addr[1:] if addr.startswith("@") else addr
        self.sock = None
        if self.address:
            self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
        self.watchdog_s = _watchdog_s(env)
        self.errors = 0
        self.sent = 0

    @property
    def enabled(self) -> bool:
        return self.sock is not None

    def notify(self, *lines: str) -> bool:
        """Send ``READY=1``, ``WATCHDOG=1``, ``STATUS=...``, ``STOPPING=1`` (one datagram)."""
        if self.sock is None:
            return False
        try:
            self.sock.sendto("\n".join(lines).encode(), self.address)
        except OSError:
            self.errors += 1
            return False
        self.sent += 1
        return True

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None


def _watchdog_s(env) -> float:
    """The watchdog period systemd expects pings within ($WATCHDOG_USEC), 0 when there is none
    or it is meant for another process ($WATCHDOG_PID)."""
    pid = env.get("WATCHDOG_PID")
    if pid and pid != str(os.getpid()):
        return 0.0
    try:
        usec = int(env.get("WATCHDOG_USEC", "0"))
    except ValueError:
        return 0.0
    return usec / 1e6 if usec > 0 else 0.0
