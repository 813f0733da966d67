"""The estimation loop's sequence rules for a sample that is due: step it, drop it as late,
or hold a jump until the next sample confirms it.

A jump of the numbering (more than JUMP_SAMPLES ahead of the last sample stepped, or more than
RESTART_BELOW below it: the sender started over) is believed only when the next sample
confirms it (at most JUMP_CONFIRM past it); else it is dropped and counted
(``unconfirmed_jumps``). One forged or corrupt number would otherwise make every real sample
late, or restart the filter. Functions of the loop's state, on its own thread.
"""

from __future__ import annotations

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


def take_in_sequence(loop: EstimationLoop, seq: int, recv: int, t: int,
                     vals: np.ndarray) -> int:
    """Returns the steps done (0, 1, or 2 when a held jump is confirmed)."""
    last = loop.last_seq
    if last >= 0 and (seq > last + JUMP_SAMPLES or seq < last - RESTART_BELOW):
        held, loop.jump = loop.jump, None
        if held is not None and 0 < seq - held[0] <= JUMP_CONFIRM:
            return _believed(loop, *held) + _believed(loop, seq, recv, t, vals)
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
            return 0
        loop._restart("sequence restarted")  # far below: the sender started over
    loop._step(seq, recv, t, vals)
    return 1
