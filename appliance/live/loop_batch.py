"""The estimation loop's batch path: a run of samples that are next in line, with nothing to
decide between them, stepped by one whole-run call of the observer (the same bits as one step
each, without the Python of a step per sample: a backlog, a replay).

Functions of the loop's state (appliance.live.loop.EstimationLoop), on its own thread.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np

from appliance.core.channels import CHANNELS
from appliance.live.loop_kernels import NM, take_run
from observers.augment import NAMES as AUG_NAMES
from observers.protocol import FLAG_MISMATCH

if TYPE_CHECKING:
    from appliance.live.loop import EstimationLoop

#: runs of at least BATCH_MIN samples, at most BATCH_MAX at a time
BATCH_MIN, BATCH_MAX = 4, 512

#: the payload's column in a run's augmented unknowns
A_PAYLOAD = AUG_NAMES.index("payload_kg")
STALE_CHECK_NS = 10_000_000  # sensor timeouts are checked every 10 ms of sensor time
#: a time step may differ from what the sequence step says by a factor of 4, give or take this
TIME_SLACK_NS = 10_000_000


def time_step_window(expect_ns: int) -> tuple[int, int]:
    """(lo, hi) of a good time step for a sequence step of ``expect_ns`` nominal
    nanoseconds: a quarter to four times it, give or take TIME_SLACK_NS."""
    return expect_ns // 4 - TIME_SLACK_NS, 4 * expect_ns + TIME_SLACK_NS


def _slots(loop: EstimationLoop, k: int, m: int) -> np.ndarray:
    r = loop.ring
    return (r.tail + k + np.arange(m)) % r.capacity

def batch_length(loop: EstimationLoop, k: int, n: int) -> int:
    """How many samples from the k-th unread one on can be stepped as one run: the filter
    is running, nothing waits in the heap or to confirm a jump, each is next in sequence,
    its time step is good and within max_gap (what the loop's _take and _step would check),
    and no replayed command falls inside. 0 when fewer than BATCH_MIN."""
    if loop.heap or not loop.started or loop.jump is not None:
        return 0
    m = min(n - k, BATCH_MAX)
    if loop.schedule:
        m = min(m, loop.schedule[0][0] - loop.calls)
        if m < BATCH_MIN:
            return 0
    r, idx = loop.ring, _slots(loop, k, m)
    seq, t = r.seq[idx], r.t_ns[idx]
    dt = np.diff(t, prepend=loop.last_t)
    lo, hi = time_step_window(loop.period_ns)
    hi = min(hi, loop.settings.max_gap_s * 1e9)
    good = ((np.diff(seq, prepend=loop.last_seq) == 1) & (dt > 0) & (dt >= lo)
            & (dt <= hi))
    return m if good.all() else int(np.argmin(good))

def step_batch(loop: EstimationLoop, k: int, m: int) -> int:
    """Step the m samples from the k-th unread one on (see batch_length) in one call, then
    publish the state after the last (as after one step: EstimationLoop.view)."""
    try:
        return _step_batch(loop, k, m)
    finally:
        loop.published.publish(loop)


def _step_batch(loop: EstimationLoop, k: int, m: int) -> int:
    c0 = time.perf_counter_ns()
    r = loop.ring
    idx = _slots(loop, k, m)
    recv, t, seq, vals = r.recv_ns[idx], r.t_ns[idx], r.seq[idx], r.values[idx]
    loop.samples_block.extend({"recv_ns": recv, "t_ns": t, "seq": seq, "values": vals}, m,
                              lambda blk: loop.sink("samples", blk))
    u_hold, u_now, z = np.empty((m, 4)), np.empty((m, 4)), np.empty((m, NM))
    present = np.empty((m, NM), np.bool_)
    changes, change_at = np.empty((m, len(CHANNELS)), np.bool_), np.empty(m, np.int64)
    before = loop.stale.copy()
    due = np.array([loop._stale_due], np.int64)
    nc = take_run(vals, t, loop.mask, loop.u, loop.last_seen, loop.seen, loop.stale, due,
                  loop.timeout_ns, STALE_CHECK_NS, u_hold, u_now, z, present, changes,
                  change_at)
    loop._stale_due = int(due[0])
    dt = np.diff(t, prepend=loop.last_t) * 1e-9
    run = loop.observer.run(u_hold, u_now, z, present, dt)
    # the timeout events, as _update_stale sends them, and the mismatch's as _step does,
    # in the order one sample at a time sends them (a step's timeouts before its mismatch)
    flips = np.flatnonzero(np.diff(run.flags & FLAG_MISMATCH, prepend=loop.flags
                                   & FLAG_MISMATCH))
    c = 0
    for j in flips:
        while c < nc and change_at[c] <= j:
            loop._stale_events(before, changes[c], int(seq[change_at[c]]))
            before = changes[c]
            c += 1
        loop.sink("event", {"event": "model_mismatch",
                            "raised": bool(run.flags[j] & FLAG_MISMATCH), "seq": int(seq[j])})
    for rest in range(c, nc):
        loop._stale_events(before, changes[rest], int(seq[change_at[rest]]))
        before = changes[rest]
    loop.u_prev[:], loop.z[:], loop.present[:] = u_hold[-1], z[-1], present[-1]
    loop.calls += m
    loop.bad_run = 0
    loop.last_seq, loop.last_t = int(seq[-1]), int(t[-1])
    loop.last_recv_ns = int(recv[-1])
    done = time.monotonic_ns()
    compute = (time.perf_counter_ns() - c0) // m
    var = np.diagonal(run.P, axis1=1, axis2=2)
    sigma = np.sqrt(np.where(var >= 0.0, var, np.nan))  # as store_estimate
    loop.estimates_block.extend(
        {"t_ns": t, "seq": seq, "latency_us": (done - recv) // 1000,
         "compute_us10": compute // 100, "x": run.x, "sigma": sigma, "P": run.P,
         "nis": run.nis, "flags": run.flags, "mask": present @ (1 << np.arange(NM)),
         "payload": run.augmented[:, :, A_PAYLOAD]}, m,
        lambda blk: loop.sink("estimates", blk))
    loop.x[:], loop.sigma[:] = run.x[-1], sigma[-1]
    loop.t_ns, loop.seq = loop.last_t, loop.last_seq
    loop.nis, loop.flags = float(run.nis[-1]), int(run.flags[-1])
    for j in range(m):
        loop.times.add(compute, done - int(recv[j]))
    loop.stats["processed"] += m
    if loop.on_estimate is not None:
        loop.on_estimate(loop)
    return m
