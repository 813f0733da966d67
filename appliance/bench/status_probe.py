"""A status probe in a process of its own, for the soak and the fault rows: every
``interval_s`` a fresh client connects to the control socket, asks for the status and times
the answer.

Its own process, because a probe on a thread of the process that feeds the twin or fuzzes
the socket times its own wait for that process's GIL as well (a numba function the twin
loads on its first call held it for 35 ms): what it reports must be the appliance's answer.
Run as ``python -m appliance.bench.status_probe SOCKET INTERVAL_S``; each line it prints is
the seconds one answer took, or ``fail``.
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time


class StatusProbe:
    """The probe process, and what it has measured so far: ``latency_s`` (one per answer),
    ``failures`` (no answer, or not ok). ``close()`` stops it and waits for its last line."""

    def __init__(self, sock: str, interval_s: float = 0.05):
        self.latency_s: list[float] = []
        self.failures = 0
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "appliance.bench.status_probe", sock, repr(interval_s)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self._reader = threading.Thread(target=self._read, name="status-probe", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            if line.strip() == "fail":
                self.failures += 1
            elif line.strip():
                self.latency_s.append(float(line))

    def worst_s(self) -> float:
        """The longest answer; infinite when one failed, or none came."""
        return max(self.latency_s) if self.latency_s and not self.failures else float("inf")

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.stdin.close()  # the probe's signal to end, after the answer it waits on
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._reader.join(10)
        self.proc.stdout.close()


def ask_status(path: str) -> float | None:
    """Seconds a fresh client waits for the status; None if no answer (in 2 s)."""
    from appliance.core.framing import ControlClient

    t = time.monotonic()
    try:
        c = ControlClient(path, timeout=2.0)
        try:
            ok = c.request("status").get("ok")
        finally:
            c.close()
    except OSError:
        return None
    return time.monotonic() - t if ok else None


def main(argv: list[str]) -> int:
    path, interval = argv[0], float(argv[1])
    ended = threading.Event()

    def watch_stdin() -> None:  # the parent closes our stdin (or dies): time to stop
        sys.stdin.read()
        ended.set()

    threading.Thread(target=watch_stdin, daemon=True).start()
    while not ended.is_set():
        t = time.monotonic()
        s = ask_status(path)
        sys.stdout.write("fail\n" if s is None else f"{s:.6f}\n")
        sys.stdout.flush()
        ended.wait(max(interval - (time.monotonic() - t), 0.0))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
