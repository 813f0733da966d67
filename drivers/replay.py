"""Recorded frames as a live source: fed on a thread at the recorded pace (scaled), with
pause, single steps, speed changes and seeking, for watching a recording in the terminal UI.

Frames go through the same decoder (UDP) or cycle assembler (CAN) as live ones, receive times
stamped now (so the screen's timing means what it means live). A seek restarts the filter at
the new place (the caller's ``on_seek``) and forgets the sequence bookkeeping.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from drivers.base import SequenceTracker, Source, new_counters

SPEEDS = (0.1, 0.25, 0.5, 1.0, 2.0, 5.0, 10.0, 50.0)


class SampleFeeder:
    """Recorded samples (a simulated recording, or an appliance recording without raw frames)
    into the ring, with the sequence bookkeeping and counters a decoder keeps: a recording
    of samples has no frames to decode. Frames: (receive ns, sensor ns, seq, values row)."""

    def __init__(self, ring):
        self.ring = ring
        self.counters = new_counters()
        self.tracker = SequenceTracker()

    def handle(self, recv_ns: int, t_ns: int, seq: int, values) -> None:
        c = self.counters
        c["received"] += 1
        c["samples"] += 1
        if self.tracker.check(seq, c) and not self.ring.push(recv_ns, t_ns, seq, values):
            c["overflows"] += 1


class ReplaySource(Source):
    """Recorded frames fed at their recorded pace (times ``speed``), with pause, step, speed
    and seek (``control``) and its place (``state``)."""

    kind = "replay"
    join_s = 2.0

    def __init__(self, frames: list, feed: Callable, counters: dict[str, int], name: str,
                 speed: float = 1.0, on_seek: Callable[[], None] | None = None,
                 tracker_owner=None):
        super().__init__(counters)
        self.frames, self.feed = frames, feed
        self.file_name = name
        self.speed = speed
        self.on_seek = on_seek
        self.tracker_owner = tracker_owner  # the decoder whose sequence tracker a seek resets
        self.index = 0
        self.paused = False
        self._steps = 0
        self._seek_to: float | None = None
        self._wake = threading.Event()
        self.t0 = frames[0][0] if frames else 0
        self.length_s = (frames[-1][0] - self.t0) / 1e9 if frames else 0.0

    @property
    def name(self) -> str:
        return f"replay:{self.file_name}"

    def _interrupt(self) -> None:
        self._wake.set()

    @property
    def position_s(self) -> float:
        i = min(self.index, len(self.frames) - 1)
        return (self.frames[i][0] - self.t0) / 1e9 if self.frames else 0.0

    def state(self) -> dict:
        return {"position_s": self.position_s, "length_s": self.length_s, "speed": self.speed,
                "paused": self.paused, "index": self.index, "frames": len(self.frames),
                "ended": self.index >= len(self.frames)}

    def control(self, action: str, value: float | None = None) -> dict:
        """pause, resume, toggle, step (``value`` frames, default 1), faster, slower (along
        SPEEDS), speed (``value``: a factor), seek (to ``value`` s from the start), seek_by
        (``value`` s from here)."""
        if action == "pause":
            self.paused = True
        elif action == "resume":
            self.paused = False
        elif action == "toggle":
            self.paused = not self.paused
        elif action == "step":
            self.paused = True
            self._steps += int(value or 1)
        elif action in ("faster", "slower"):
            i = min(range(len(SPEEDS)), key=lambda k: abs(SPEEDS[k] - self.speed))
            i += 1 if action == "faster" else -1
            self.speed = SPEEDS[min(max(i, 0), len(SPEEDS) - 1)]
        elif action == "speed":
            if type(value) not in (int, float) or not 0 < value <= 1000:
                raise ValueError("speed must be a factor in (0, 1000]")
            self.speed = float(value)
        elif action in ("seek", "seek_by"):
            if type(value) not in (int, float):
                raise ValueError("seek needs a number of seconds")
            target = value if action == "seek" else self.position_s + value
            self._seek_to = min(max(float(target), 0.0), self.length_s)
        else:
            raise ValueError(f"unknown replay action {action!r}")
        self._wake.set()
        return self.state()

    def _run(self) -> None:
        wall0, rec0 = time.monotonic_ns(), self.t0
        while not self.stopping:
            if self._seek_to is not None:
                t = self.t0 + int(self._seek_to * 1e9)
                self._seek_to = None
                self.index = next((i for i, f in enumerate(self.frames) if f[0] >= t),
                                  len(self.frames))
                if self.tracker_owner is not None:
                    self.tracker_owner.tracker = SequenceTracker()
                if self.on_seek is not None:
                    self.on_seek()
                wall0, rec0 = time.monotonic_ns(), self.frames[min(self.index,
                                                                    len(self.frames) - 1)][0]
            if self.index >= len(self.frames) or (self.paused and not self._steps):
                self._wake.wait(0.1)
                self._wake.clear()
                wall0 = time.monotonic_ns()
                if self.index < len(self.frames):
                    rec0 = self.frames[self.index][0]
                continue
            f = self.frames[self.index]
            if self._steps:
                self._steps -= 1
            else:
                due = wall0 + int((f[0] - rec0) / self.speed)
                left = due - time.monotonic_ns()
                if left > 0:
                    self._wake.wait(min(left, 50_000_000) / 1e9)
                    self._wake.clear()
                    continue
            self.feed(time.monotonic_ns(), f)
            self.index += 1
