"""A consistent copy of the estimation loop's published state, for other threads (the control
socket's snapshots).

A step works on the loop's own arrays; once it is done the loop copies what a view shows into
``Published`` (publish()), bumping its ``version`` before and after (odd meanwhile: a
seqlock). A reader copies while the version is even, and keeps the copy if the version has
not changed since; else it yields and tries again. So a snapshot is never half of one step and
half of the next, the loop never waits for a reader, and a reader waits for the few
microseconds of a copy, not for a step: a filter's start from the pressures alone takes 30 ms,
and a status that waited for it took as long.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from appliance.live.loop import EstimationLoop

#: copies tried before the last one is given as it is
VIEW_TRIES = 10_000


@dataclass(frozen=True)
class LoopView:
    """One consistent copy of the loop's published state."""

    t_ns: int
    seq: int
    started: bool
    x: np.ndarray
    sigma: np.ndarray
    nis: float
    flags: int
    z: np.ndarray
    u: np.ndarray
    mask: np.ndarray
    stale: np.ndarray
    seen: np.ndarray  # samples with each channel's value (CHANNELS order)
    observer: object


class Published:
    """What a view copies, as the last step left it: written by the loop's thread alone."""

    def __init__(self, nm: int, nch: int):
        self.version = 0  # even between copies in, odd while one is written
        self.f = np.full(12 + nm, np.nan)  # x, sigma, u, z: one copy for the four
        self.x, self.sigma, self.u, self.z = (self.f[0:4], self.f[4:8], self.f[8:12],
                                              self.f[12:])
        self.seen = np.zeros(nch, np.int64)
        self.stale = np.zeros(nch, np.bool_)
        self.t_ns, self.seq, self.started, self.nis, self.flags = 0, -1, False, math.nan, 0

    def publish(self, loop: EstimationLoop) -> None:
        """The loop's state after a step (loop.state holds its x, sigma, u, z)."""
        self.version += 1
        try:
            self.f[:] = loop.state
            self.seen[:] = loop.seen
            self.stale[:] = loop.stale
            self.t_ns, self.seq, self.started = loop.t_ns, loop.seq, loop.started
            self.nis, self.flags = loop.nis, loop.flags
        finally:
            self.version += 1


def consistent_view(loop: EstimationLoop) -> LoopView:
    pub = loop.published
    for _ in range(VIEW_TRIES):
        v = pub.version
        if v % 2 == 0:
            got = _copy(pub, loop)
            if pub.version == v:
                return got
        time.sleep(0)  # let the copy end
    return _copy(pub, loop)


def _copy(pub: Published, loop: EstimationLoop) -> LoopView:
    return LoopView(pub.t_ns, pub.seq, pub.started, pub.x.copy(), pub.sigma.copy(), pub.nis,
                    pub.flags, pub.z.copy(), pub.u.copy(), loop.mask.copy(), pub.stale.copy(),
                    pub.seen.copy(), loop.observer)
