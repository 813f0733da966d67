"""A consistent copy of the estimation loop's published state, for other threads (the control
socket's snapshots).

The loop bumps its ``version`` before and after a step writes the estimate and what it was
made from (odd meanwhile: a seqlock). A reader copies while the version is even, and keeps
the copy if the version has not changed since; else it yields and tries again. So a snapshot is
never half of one step and half of the next, and the loop never waits for a reader.
"""

from __future__ import annotations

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


def consistent_view(loop: EstimationLoop) -> LoopView:
    for _ in range(VIEW_TRIES):
        v = loop.version
        if v % 2 == 0:
            got = _copy(loop)
            if loop.version == v:
                return got
        time.sleep(0)  # let the step end (a particle filter's takes up to a millisecond)
    return _copy(loop)


def _copy(loop: EstimationLoop) -> LoopView:
    return LoopView(loop.t_ns, loop.seq, loop.started, loop.x.copy(), loop.sigma.copy(),
                    loop.nis, loop.flags, loop.z.copy(), loop.u.copy(), loop.mask.copy(),
                    loop.stale.copy(), loop.seen.copy(), loop.observer)
