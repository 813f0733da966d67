"""What every sample source shares: its counters and the sequence-number bookkeeping.

A source's receive thread decodes frames into samples and pushes them into its ring; the
counters say what happened to every frame. Sequence numbers are checked on arrival: a number
seen before is a duplicate (dropped), one below the highest seen is out of order (kept; the
estimation loop decides whether it is still in time), a jump skips samples (a gap).
"""

from __future__ import annotations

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
