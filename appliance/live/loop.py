"""The estimation loop: samples from the ring, in sequence order, one filter step each.

Symbols: z the measured channels (s1, s2, gyro1, gyro2), u the pressures (inputs), t the sensor
time (ns). Order: samples go through a small reorder buffer (a heap on the sequence number) and
leave it when next in line, or when they have waited ``reorder_ms`` (by receive times) for a
missing predecessor; before a sample enters, whatever was due at its receipt is stepped, so
the order of steps follows from the arrivals alone and a replay repeats it exactly. A sample
at or below the last processed number is late and dropped; a jump of the numbering is believed
only when the next sample confirms it (appliance.live.loop_sequence). dt comes from the sensor
timestamps; a sample whose time does not advance, or advances by more than four times or less
than a quarter of what its sequence step says (give or take 10 ms), is dropped as a bad time
(after ``BAD_TIME_RESTART`` of them in a row the filter restarts: the sender's clock jumped);
a silence longer than ``max_gap_s`` restarts the filter at that sample.
"""

from __future__ import annotations

import heapq
import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from appliance.config import Config
from appliance.core.channels import CHANNELS
from appliance.core.ring import SampleRing
from appliance.live.loop_batch import (
    BATCH_MIN,
    STALE_CHECK_NS,
    batch_length,
    step_batch,
    time_step_window,
)
from appliance.live.loop_commands import (
    LoopCommand,
    ReplaySeek,
    RestartFilter,
    UseObserver,
    UseSensors,
)
from appliance.live.loop_kernels import NM, store_estimate, take_sample
from appliance.live.loop_kernels import warm as warm_loop_kernels
from appliance.live.loop_sequence import take_in_sequence
from appliance.live.loop_view import LoopView, Published, consistent_view
from appliance.live.timing import StepTimes
from appliance.live.wakeup import Wakeup
from appliance.recording.blocks import ESTIMATE_COLUMNS, SAMPLE_COLUMNS, Block
from observers.protocol import FLAG_MISMATCH

BAD_TIME_RESTART = 50

log = logging.getLogger("boomstate.loop")
#: how long stop() waits for the thread's step to end (under the unit's TimeoutStopSec of 30)
STOP_WAIT_S = 10.0


@dataclass(frozen=True)
class LoopSettings:
    rate_hz: float = 1000.0          # the sender's nominal rate: time steps are checked with it
    reorder_ms: float = 0.0          # how long a sample waits for a missing predecessor
    sensor_timeout_ms: float = 100.0  # a channel silent for longer is stale (counted)
    max_gap_s: float = 1.0           # a longer silence restarts the filter
    block_rows: int = 100            # samples and estimates are handed on in blocks of this

    @classmethod
    def from_config(cls, cfg: Config) -> LoopSettings:
        return cls(rate_hz=cfg.input.rate_hz, reorder_ms=cfg.loop.reorder_ms,
                   sensor_timeout_ms=cfg.loop.sensor_timeout_ms, max_gap_s=cfg.loop.max_gap_s)


class EstimationLoop:
    """Owns the observer and runs it on its own thread; commands arrive on ``commands``.

    ``sink(kind, payload)`` receives ``("samples", block)``, ``("estimates", block)`` and
    ``("event", dict)``; ``on_estimate(loop)`` is called after every step, or run of steps
    (the 40 Hz output checks its clock there). Other threads read what the last step
    published, through ``view()``.
    """

    def __init__(self, ring: SampleRing, counters: dict[str, int], observer, mask: np.ndarray,
                 settings: LoopSettings = LoopSettings(),
                 sink: Callable[[str, object], None] | None = None,
                 on_estimate: Callable[[EstimationLoop], None] | None = None,
                 pump=None, watchdog: Callable[[EstimationLoop], None] | None = None):
        self.ring, self.counters, self.settings = ring, counters, settings
        self.observer = observer
        self.mask = np.array(mask, dtype=np.bool_)
        observer.use_sensors(self.mask)
        self.sink = sink or (lambda kind, payload: None)
        self.on_estimate = on_estimate
        self.commands: queue.SimpleQueue = queue.SimpleQueue()
        self.times = StepTimes()
        self.samples_block = Block(SAMPLE_COLUMNS, settings.block_rows)
        self.estimates_block = Block(ESTIMATE_COLUMNS, settings.block_rows)
        self.heap: list = []
        self.stats = dict.fromkeys(("processed", "bad_time", "restarts", "waiting", "stale_events",
                                    "unconfirmed_jumps", "late", "taken_back"), 0)
        self.jump: tuple | None = None  # (seq, recv, t, values) of a jump held to confirm
        self.late_run = (0, -1)  # late samples in a row going on from each other; the last
        self.period_ns = int(round(1e9 / settings.rate_hz))
        self.timeout_ns = int(settings.sensor_timeout_ms * 1e6)
        self.wait_ns = int(settings.reorder_ms * 1e6)
        self.started = False
        self.calls = 0  # samples that reached a step; commands are recorded against it
        self.schedule: list[tuple[int, LoopCommand]] = []  # (call, command): a replay's
        self.last_seq, self.last_t, self.bad_run = -1, 0, 0
        self.state = np.full(12 + NM, np.nan)  # x, sigma, u, z: published in one copy
        self.x, self.sigma, self.u, self.z = (self.state[0:4], self.state[4:8],
                                              self.state[8:12], self.state[12:])
        self.u_prev = np.full(4, np.nan)
        self.last_seen = np.full(len(CHANNELS), -(2**62), np.int64)
        self.seen = np.zeros(len(CHANNELS), np.int64)  # samples with each channel's value
        self.stale = np.zeros(len(CHANNELS), np.bool_)
        self._stale_due = -(2**62)
        self.present = np.zeros(NM, np.bool_)
        self.t_ns, self.seq, self.nis, self.flags = 0, -1, math.nan, 0
        self.published = Published(NM, len(CHANNELS))  # what view() copies
        # a source with a file descriptor and pump() (UDP) is read on this thread: no hand-over
        # between threads (a GIL switch and a wake-up per sample); others push from their own
        self.pump = pump
        self.watchdog = watchdog  # called on every pass of the loop's thread (and only there)
        self.last_recv_ns = 0
        self._wakeup = Wakeup(pump.fileno() if pump is not None else None)
        if pump is None:
            ring.notify = self._wakeup.wake  # a source thread's push wakes the loop
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="estimator", daemon=True)
        warm_loop_kernels()

    # ---- life cycle -------------------------------------------------------------------

    def start(self) -> None:
        self._thread.start()

    def command(self, cmd: LoopCommand) -> None:
        """Queue a command for the loop's thread and wake it (see ``apply``)."""
        self.commands.put(cmd)
        self.wake()

    def wake(self) -> None:
        self._wakeup.wake()

    def stop(self) -> None:
        """Stop the thread after its current step, then hand on the partly filled blocks. A
        thread still inside its step after STOP_WAIT_S is left alone: stepping the held
        samples or taking the blocks beside it would race the filter's arrays, so those are
        not handed on (what the recorder has is whole) and the failure is logged."""
        self._stop.set()
        self.wake()
        if self._thread.is_alive():
            self._thread.join(timeout=STOP_WAIT_S)
        if self._thread.is_alive():
            log.error("the estimation loop did not stop within %.0f s (still inside a step):"
                      " its last %d samples are not recorded", STOP_WAIT_S,
                      self.samples_block.n + len(self.heap))
            return
        self.finish()
        self.flush()
        self.close()

    def close(self) -> None:
        """Release the wake-up pipe and selector (a loop driven without its thread)."""
        self._wakeup.close()

    def flush(self) -> None:
        if self.samples_block.n:
            self.sink("samples", self.samples_block.take())
        if self.estimates_block.n:
            self.sink("estimates", self.estimates_block.take())

    def _run(self) -> None:
        while not self._stop.is_set():
            self._wakeup.wait(self._wait_s())
            # the reorder window's clock: when the pump began, where it emptied the socket (a
            # sample the loop was too busy to read is not late for that); else none (0)
            began = time.monotonic_ns()
            self.poll(None if self.pump is None else began if self.pump.pump() else 0)
            if self.watchdog is not None:
                self.watchdog(self)

    def _wait_s(self) -> float:
        if not self.heap or self.settings.reorder_ms <= 0:
            return 0.05
        due = self.heap[0][1] + self.settings.reorder_ms * 1e6 - time.monotonic_ns()
        return min(0.05, max(due * 1e-9, 0.0))

    # ---- one pass: commands, then every sample that is due ----------------------------

    def poll(self, now_ns: int | None = None) -> int:
        """Apply pending commands, drain the ring, step every sample that is due (``now_ns``:
        the clock for the reorder window, the monotonic clock by default)."""
        while not self.commands.empty():
            self.apply(self.commands.get_nowait())
        done = self._drain()
        return done + self._process_due(time.monotonic_ns() if now_ns is None else now_ns)

    def _drain(self) -> int:
        """Take the ring's samples in arrival order. Before each goes into the reorder heap,
        whatever was due at its receive time is stepped: the order of steps is then a function
        of the arrivals alone (their order and receive times), not of how many samples one
        poll happened to find, so a replay of the arrivals steps exactly as the live run.
        A run of samples that are next in line with nothing to decide between them (see
        batch_length) is stepped by one whole-run call of the observer: the same bits as one
        step each, without the Python of a step per sample (a backlog, a replay)."""
        r, blk = self.ring, self.samples_block
        n = len(r)
        done = 0
        k = retry = 0
        while k < n:
            if k >= retry and n - k >= BATCH_MIN:
                m = batch_length(self, k, n)
                if m >= BATCH_MIN:
                    done += step_batch(self, k, m)
                    k += m
                    continue
                retry = k + m + 1  # past the sample that ended the run: one at a time there
            i = r.slot(k)
            k += 1
            recv, seq, t = int(r.recv_ns[i]), int(r.seq[i]), int(r.t_ns[i])
            vals = r.values[i]
            c, j = blk.cols, blk.n
            c["recv_ns"][j], c["t_ns"][j], c["seq"][j] = recv, t, seq
            c["values"][j] = vals
            blk.n += 1
            if blk.full:
                self.sink("samples", blk.take())
            if self.heap and seq == self.last_seq + 1:  # what the heap waits for: next, even
                # when a loop held up past the window reads it late by its own clock
                done += self._take(seq, recv, t, vals) + self._process_due(recv)
                continue
            if self.heap:
                done += self._process_due(recv)
            if not self.heap and not self._held(seq, recv, recv):
                done += self._take(seq, recv, t, vals)  # due at once: no trip through the heap
            else:
                heapq.heappush(self.heap, (seq, recv, t, vals.copy()))
        r.release(n)
        return done

    def _held(self, seq: int, recv: int, now_ns: int) -> bool:
        """Whether a sample waits for a missing predecessor (within the reorder window)."""
        return seq > self.last_seq + 1 and self.last_seq >= 0 and self.wait_ns > 0 \
            and now_ns - recv < self.wait_ns

    def _process_due(self, now_ns: int) -> int:
        done = 0
        while self.heap:
            seq, recv, t, vals = self.heap[0]
            if self._held(seq, recv, now_ns):
                break
            heapq.heappop(self.heap)
            done += self._take(seq, recv, t, vals)
        return done

    def _take(self, seq: int, recv: int, t: int, vals: np.ndarray) -> int:
        """Step a sample that is due, drop it as late, or hold a jump until the next sample
        confirms it (appliance.live.loop_sequence); returns the steps done."""
        return take_in_sequence(self, seq, recv, t, vals)

    def view(self) -> LoopView:
        """The published estimate, copied whole from another thread (appliance.live.loop_view)."""
        return consistent_view(self)

    def finish(self) -> int:
        """Step everything still held for the reorder window (the end of a stream); a jump
        still held was never confirmed."""
        done = self._process_due(2**62)
        if self.jump is not None:
            self.jump = None
            self.stats["unconfirmed_jumps"] += 1
        return done

    # ---- one sample -------------------------------------------------------------------

    def _step(self, seq: int, recv: int, t: int, vals: np.ndarray) -> None:
        c0 = time.perf_counter_ns()
        while self.schedule and self.schedule[0][0] <= self.calls:
            self.apply(self.schedule.pop(0)[1])  # a replayed command, at its recorded step
        self.calls += 1
        self.last_recv_ns = recv
        if self.started:
            dt_ns = t - self.last_t
            expect = (seq - self.last_seq) * self.period_ns
            lo, hi = time_step_window(expect)
            if dt_ns <= 0 or not lo <= dt_ns <= hi:
                self.stats["bad_time"] += 1
                self.bad_run += 1
                if self.bad_run >= BAD_TIME_RESTART:
                    self._restart("the sensor clock jumped")
                return
            if dt_ns > self.settings.max_gap_s * 1e9:
                self._restart(f"a gap of {dt_ns / 1e9:.3f} s")
        self.bad_run = 0
        try:
            self._estimate(seq, recv, t, vals, c0)
        finally:
            self.published.publish(self)  # for view(): see appliance.live.loop_view

    def _estimate(self, seq: int, recv: int, t: int, vals: np.ndarray, c0: int) -> None:
        """The sample into the inputs and measurements, one filter step, the estimate out."""
        take_sample(vals, self.mask, t, self.u, self.u_prev, self.z, self.present,
                    self.last_seen, self.seen)
        if t >= self._stale_due:  # timeouts are checked every 10 ms of sensor time
            self._stale_due = t + STALE_CHECK_NS
            self._update_stale(t)
        obs = self.observer
        if not self.started:
            if not np.all(np.isfinite(self.u)):
                self.stats["waiting"] += 1  # no pressure reading yet in some chamber
                self.last_seq = seq
                return
            # start, then a step of length 0 with the same sample: what a whole-run call
            # does with its first row, so live and file estimates agree bit for bit
            obs.start(self.z, self.present, self.u)
            flags, nis = obs.step(self.u, self.z, self.present, 0.0)
            self.started = True
        else:
            flags, nis = obs.step(self.u_prev, self.z, self.present, (t - self.last_t) * 1e-9)
        self.last_seq, self.last_t = seq, t
        c, j = self.estimates_block.cols, self.estimates_block.n
        store_estimate(obs.x, obs.P, self.x, self.sigma, c["x"][j], c["sigma"][j], c["P"][j])
        obs.payload_into(c["payload"][j])
        if (flags ^ self.flags) & FLAG_MISMATCH:
            self.sink("event", {"event": "model_mismatch", "raised": bool(flags & FLAG_MISMATCH),
                                "seq": seq})
        self.t_ns, self.seq, self.nis, self.flags = t, seq, nis, flags
        done = time.monotonic_ns()
        compute = time.perf_counter_ns() - c0
        self.times.add(compute, done - recv)
        self.stats["processed"] += 1
        self._record_estimate(recv, done, compute)
        if self.on_estimate is not None:
            self.on_estimate(self)

    def _record_estimate(self, recv: int, done: int, compute: int) -> None:
        blk = self.estimates_block
        c, j = blk.cols, blk.n
        c["t_ns"][j], c["seq"][j] = self.t_ns, self.seq
        c["latency_us"][j], c["compute_us10"][j] = (done - recv) // 1000, compute // 100
        c["nis"][j], c["flags"][j] = self.nis, self.flags  # x, sigma, P: store_estimate
        pr = self.present
        c["mask"][j] = int(pr[0]) | int(pr[1]) << 1 | int(pr[2]) << 2 | int(pr[3]) << 3
        blk.n += 1
        if blk.full:
            self.sink("estimates", blk.take())

    def _update_stale(self, t: int) -> None:
        stale = (t - self.last_seen) > self.timeout_ns
        if np.any(stale != self.stale):
            self._stale_events(self.stale, stale, self.last_seq + 1)
            self.stale[:] = stale

    def _stale_events(self, before: np.ndarray, after: np.ndarray, seq: int) -> None:
        for i in np.flatnonzero(after & ~before):
            self.stats["stale_events"] += 1
            self.sink("event", {"event": "sensor_timeout", "channel": CHANNELS[i], "seq": seq})
        for i in np.flatnonzero(~after & before):
            self.sink("event", {"event": "sensor_back", "channel": CHANNELS[i], "seq": seq})

    def _restart(self, why: str) -> None:
        self.stats["restarts"] += 1
        self.started = False
        self.bad_run = 0
        self.last_seq = -1
        self.jump = None
        self.u[:] = np.nan
        self.sink("event", {"event": "restart", "reason": why})

    # ---- commands (applied on the loop's own thread, between samples) -----------------

    def apply(self, cmd: LoopCommand) -> None:
        """Carry out a command (appliance.live.loop_commands); sensor, observer and reset
        changes are recorded as events at the step they apply to, so a replay repeats them."""
        at, step = self.last_seq + 1, self.calls
        match cmd:
            case UseSensors(mask=mask):
                self.mask[:] = mask
                self.observer.use_sensors(self.mask)
                self.sink("event", {"event": "sensors", "mask": [bool(b) for b in self.mask],
                                    "seq": at, "step": step})
            case UseObserver(observer=new, description=description):
                new.use_sensors(self.mask)
                if self.started:
                    new.reset(self.observer.x.copy(), self.observer.P.copy())
                self.observer = new
                self.sink("event", {"event": "observer", **description, "seq": at,
                                    "step": step})
            case RestartFilter():
                self.started = False
                self.sink("event", {"event": "reset", "seq": at, "step": step})
            case ReplaySeek():  # start afresh, whatever the numbers say
                self.heap.clear()
                self._restart("replay seek")
            case _:
                raise ValueError(f"unknown loop command {cmd!r}")
