"""The estimation loop's sequence rules for a sample that is due: step it, drop it as late,
or hold a jump until the next sample confirms it.

A jump of the numbering (more than JUMP_SAMPLES ahead of the last sample stepped, or more than
RESTART_BELOW below it: the sender started over) is believed only when the next sample
confirms it (at most JUMP_CONFIRM past it); else it is dropped and counted
(``unconfirmed_jumps``). One forged or corrupt number would otherwise make every real sample
late, or restart the filter. The first sample of all (and the first after a restart) is such
a jump, from nothing: a forged number that comes before the sender's first would otherwise set
the numbering.

Where a jump was believed all the same (two forged numbers in a row confirm each other), the
numbering it left does not stop: LATE_TAKEOVER samples in a row that are late and go on from
each other show the loop followed a stray, and it restarts on them (``taken_back``). A
forger on the sender's own address can still feed the filter its own samples; against that,
the datagrams' authentication (drivers.udp.auth). Functions of the loop's state, on its own
thread.
"""

from __future__ import annotations

import heapq
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from appliance.live.loop import EstimationLoop

#: a sequence step past this is a jump, held until the next sample confirms it; at most
#: JUMP_CONFIRM past the held one does (a loss of a few samples around the jump)
JUMP_SAMPLES = 100
JUMP_CONFIRM = 16
#: a sample this far below the last stepped one is the sender starting over, not a late one
RESTART_BELOW = 100_000
#: late samples in a row, each at most JUMP_CONFIRM past the one before, that take the
#: numbering back from a jump the loop followed (50 ms at 1 kHz)
LATE_TAKEOVER = 50


def take_in_sequence(loop: EstimationLoop, seq: int, recv: int, t: int,
                     vals: np.ndarray) -> int:
    """Returns the steps done (0, 1, or 2 when a held jump is confirmed)."""
    last = loop.last_seq
    if last < 0 or seq > last + JUMP_SAMPLES or seq < last - RESTART_BELOW:
        held, loop.jump = loop.jump, None
        if held is not None and 0 < seq - held[0] <= JUMP_CONFIRM:
            done = _believed(loop, *held)
            if seq == held[0] + 1 or loop.wait_ns <= 0:
                return done + _believed(loop, seq, recv, t, vals)
            # numbers between the two are missing: this one waits for them as any sample does
            # (the reorder window), or the one the link sent after it would be late
            heapq.heappush(loop.heap, (seq, recv, t, vals.copy()))
            return done
        if held is not None:
            loop.stats["unconfirmed_jumps"] += 1
        loop.jump = (seq, recv, t, vals.copy())
        return 0
    if loop.jump is not None:  # the sequence went on where it was: the jump was stray
        loop.jump = None
        loop.stats["unconfirmed_jumps"] += 1
    return _believed(loop, seq, recv, t, vals)


def _believed(loop: EstimationLoop, seq: int, recv: int, t: int, vals: np.ndarray) -> int:
    if seq <= loop.last_seq:
        if seq >= loop.last_seq - RESTART_BELOW:
            # the loop's own count (a CAN source counts late frames in its counters on its
            # thread): the runtime reports their sum
            loop.stats["late"] += 1
            if not _takes_back(loop, seq):
                return 0
            loop.stats["taken_back"] += 1
            loop._restart("the numbering went on below a jump: the jump was stray")
        else:
            loop._restart("sequence restarted")  # far below: the sender started over
    loop.late_run = (0, -1)
    loop._step(seq, recv, t, vals)
    return 1


def _takes_back(loop: EstimationLoop, seq: int) -> bool:
    """Count a late sample into the run of late ones that go on from each other; whether the
    run is long enough to take the numbering back."""
    n, prev = loop.late_run
    n = n + 1 if 0 < seq - prev <= JUMP_CONFIRM else 1
    loop.late_run = (n, seq)
    return n >= LATE_TAKEOVER
