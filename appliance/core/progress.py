"""A progress bar on the terminal for long work (estimate, replay, evaluate): on stderr, and
only where stderr is a terminal, so that piped output and --json stay clean."""

from __future__ import annotations

import sys
import time
from typing import TextIO

#: the bar's width in cells, the least time between two redraws, and how long work runs
#: before a bar appears (quick work shows none)
WIDTH = 30
REDRAW_S = 0.1
DELAY_S = 0.5


class Progress:
    """``update(done)`` redraws ``label [####    ] done/total unit, elapsed, ETA`` at most
    every REDRAW_S, from ``delay_s`` after the start; ``close()`` ends the line where one was
    drawn. enabled None: where ``stream`` is a terminal."""

    def __init__(self, label: str, total: int, unit: str = "", stream: TextIO | None = None,
                 enabled: bool | None = None, delay_s: float = DELAY_S):
        self.label, self.total, self.unit = label, max(int(total), 0), unit
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.t0 = time.monotonic()
        self.delay_s = delay_s
        self._last = -1.0
        self.drawn = False
        self.done = 0

    def line(self, done: int, now: float) -> str:
        """The bar's text for ``done`` of the total at ``now`` (monotonic s)."""
        done = min(max(int(done), 0), self.total)
        frac = done / self.total if self.total else 1.0
        elapsed = now - self.t0
        eta = f", {elapsed * (1 - frac) / frac:.0f} s left" if 0 < frac < 1 else ""
        unit = f" {self.unit}" if self.unit else ""
        return (f"{self.label} [{'#' * int(WIDTH * frac):<{WIDTH}}] {done:,}/{self.total:,}"
                f"{unit}, {elapsed:.0f} s{eta}")

    def update(self, done: int, total: int | None = None) -> None:
        """``done`` of the total (``total``: a new total, where it is learnt late)."""
        self.done = done
        if total is not None:
            self.total = max(int(total), 0)
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self.t0 < self.delay_s or (now - self._last < REDRAW_S
                                            and done < self.total):
            return
        self._last = now
        self.drawn = True
        self.stream.write("\r" + self.line(done, now) + " \x1b[K")
        self.stream.flush()

    def close(self) -> None:
        """End the bar's line, the last state drawn in full (nothing where no bar was
        drawn)."""
        if self.enabled and self.drawn:
            self.stream.write("\r" + self.line(self.done, time.monotonic()) + " \x1b[K\n")
            self.stream.flush()
        self.enabled = False

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
