"""What the estimation loop can be told, as named types: queued by the runtime (from a control
command) or scheduled by a replay at the step where the live run applied them, and carried out
on the loop's own thread between two samples (EstimationLoop.apply)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from observers.protocol import Observer


@dataclass(frozen=True)
class UseSensors:
    """Measure the channels of ``mask`` (s1, s2, gyro1, gyro2) from the next sample on."""

    mask: np.ndarray


@dataclass(frozen=True)
class UseObserver:
    """Hand the estimate over to ``observer`` (it starts from the running one's x and P);
    ``description`` is its describe(), for the event."""

    observer: Observer
    description: dict


@dataclass(frozen=True)
class RestartFilter:
    """Start the filter afresh from the next sample."""


@dataclass(frozen=True)
class ReplaySeek:
    """A replay jumped: drop what waits for reordering and restart the filter."""


LoopCommand = UseSensors | UseObserver | RestartFilter | ReplaySeek
