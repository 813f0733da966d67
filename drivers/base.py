"""What every sample source shares: the ``Source`` base (its thread, stop event, counters and
what a consumer may ask of it), the counters, and the sequence-number bookkeeping.

A source's receive thread decodes frames into samples and pushes them into its ring; the
counters say what happened to every frame. Sequence numbers are checked on arrival: a number
seen before is a duplicate (dropped), one below the highest seen is out of order (kept; the
estimation loop decides whether it is still in time), a jump skips samples (a gap).
"""

from __future__ import annotations

import threading
from abc import ABC, abstractmethod
from typing import ClassVar

import numpy as np

#: counters of a source, in the order snapshots and diagnostics list them
COUNTER_NAMES = ("received", "samples", "malformed", "unknown", "bad_values", "rejected",
                 "duplicates", "out_of_order", "late", "gaps", "overflows", "restarts",
                 "incomplete")


def new_counters() -> dict[str, int]:
    """received: frames; samples: samples decoded; malformed: frames dropped as undecodable;
    unknown: CAN frames of ids the DBC does not describe; bad_values: non-finite or
    out-of-range values (that channel absent); rejected: senders not allowed; duplicates;
    out_of_order: arrived below the highest sequence seen; late: dropped by the loop as too
    old; gaps: sequence numbers never seen; overflows: ring full; restarts: the sender's
    sequence started over; incomplete: CAN cycles with frames missing."""
    return dict.fromkeys(COUNTER_NAMES, 0)


class Source(ABC):
    """A sample source: frames in, samples into a ring, on a thread of its own.

    A subclass says its ``kind`` and ``name`` and implements ``_run`` (the receive loop, until
    ``stopping``); ``_release`` frees what it holds once the thread has ended. A source that
    the estimation loop can read on its own thread (no hand-over between threads) sets
    ``pumped`` and has ``fileno()`` and ``pump()`` (the UDP source); a replay answers ``state``
    and ``control``.
    """

    kind: ClassVar[str] = ""
    #: the loop reads this source on its own thread through fileno() and pump()
    pumped: ClassVar[bool] = False
    #: how long close() waits for the thread
    join_s: ClassVar[float] = 1.0

    def __init__(self, counters: dict[str, int] | None = None):
        self.counters = new_counters() if counters is None else counters
        self.last_error = ""
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"{self.kind}-source",
                                        daemon=True)

    @property
    @abstractmethod
    def name(self) -> str:
        """Where the samples come from, for status lines and snapshots ('udp:HOST:PORT')."""

    def start(self) -> None:
        self._thread.start()

    def alive(self) -> bool:
        """Whether the receive thread runs (False before start and after close)."""
        return self._thread.is_alive()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def close(self) -> None:
        """Stop the thread (if started), then release the source's resources."""
        self._stop.set()
        self._interrupt()
        if self._thread.is_alive():
            self._thread.join(timeout=self.join_s)
        self._release()

    @abstractmethod
    def _run(self) -> None:
        """The receive loop, on the source's thread, until ``stopping``."""

    def _interrupt(self) -> None:  # noqa: B027 (a hook: most sources need nothing here)
        """Wake a receive loop that waits (on close)."""

    def _release(self) -> None:  # noqa: B027 (a hook: most sources need nothing here)
        """Free the socket, bus or file (after the thread ended)."""

    def state(self) -> dict | None:
        """A replay's place (position, speed, paused); None for live input."""
        return None

    def control(self, action: str, value: float | None = None) -> dict:
        """A replay's pause, step, speed and seek; live input has none."""
        raise ValueError("not a replay: this appliance reads live input")


class SequenceTracker:
    """Classifies arriving sequence numbers against a window of the most recent ones.

    A number more than ``window`` away from the highest seen is passed on untracked, so one
    corrupt number cannot derail the bookkeeping; a second one that follows it (within
    ``CONFIRM``) shows the sender really jumped or started over: tracking restarts there.
    """

    CONFIRM = 16

    def __init__(self, window: int = 4096):
        self.window = window
        self.seen = np.full(window, -1, np.int64)
        self.highest = -1
        self.candidate = -1

    def check(self, seq: int, counters: dict[str, int]) -> bool:
        """Count what ``seq`` is; False for a duplicate (drop it), True to pass it on."""
        w = self.window
        if self.highest >= 0 and not self.highest - w <= seq <= self.highest + w:
            if self.candidate >= 0 and 0 < seq - self.candidate <= self.CONFIRM:
                counters["restarts"] += 1
                self.seen[:] = -1
                self.highest = -1
            else:
                self.candidate = seq
                return True
        self.candidate = -1
        slot = seq % w
        if self.seen[slot] == seq:
            counters["duplicates"] += 1
            return False
        self.seen[slot] = seq
        if self.highest < 0:
            self.highest = seq
        elif seq > self.highest:
            counters["gaps"] += seq - self.highest - 1
            self.highest = seq
        else:
            counters["out_of_order"] += 1
            counters["gaps"] = max(counters["gaps"] - 1, 0)  # it filled a gap after all
        return True
