"""How the loop's thread sleeps: on a selector over a wake-up pipe (written by ``wake`` from any
thread) and, where the source has one, the source's own socket, so that a datagram or a command
wakes it at once and a quiet loop costs nothing."""

from __future__ import annotations

import os
import selectors


class Wakeup:
    def __init__(self, source_fd: int | None = None):
        self._r, self._w = os.pipe()
        os.set_blocking(self._r, False)
        os.set_blocking(self._w, False)
        self._sel = selectors.DefaultSelector()
        self._sel.register(self._r, selectors.EVENT_READ)
        if source_fd is not None:
            self._sel.register(source_fd, selectors.EVENT_READ)

    def wait(self, timeout_s: float) -> None:
        """Sleep until woken, the source is readable, or ``timeout_s`` passed."""
        for key, _ in self._sel.select(timeout_s):
            if key.fd == self._r:
                self._drain()

    def wake(self) -> None:
        try:
            os.write(self._w, b"!")
        except (BlockingIOError, OSError):
            pass  # the pipe is full of wake-ups already, or closed at the end

    def close(self) -> None:
        if self._r < 0:
            return
        self._sel.close()
        os.close(self._r)
        os.close(self._w)
        self._r = self._w = -1

    def _drain(self) -> None:
        try:
            while os.read(self._r, 4096):
                pass
        except BlockingIOError:
            pass
