"""The estimation loop on samples pushed into its ring: order, timing rules, commands, and
agreement with the whole-run estimate of the same data."""

import threading
import time
from pathlib import Path

import numpy as np
import pytest

from appliance.core.channels import CHANNELS, parse_sensor_set
from appliance.core.ring import SampleRing
from appliance.live import loop as loop_module
from appliance.live.loop import BAD_TIME_RESTART, EstimationLoop, LoopSettings
from appliance.live.loop_batch import step_batch
from appliance.live.loop_commands import UseObserver, UseSensors
from appliance.recording.files import load
from drivers.base import new_counters
from observers.estimate import estimate
from observers.model.params import load_params
from observers.pf import ParticleFilter
from observers.tuning import load_pf_tuning, load_tuning
from observers.ukf import Ukf

REF = Path(__file__).resolve().parents[2] / "recordings" / "cycle-40s.mcap"


@pytest.fixture(scope="module")
def sensors():
    return load(REF).sensors[:3000]


def rows(sensors):
    return np.column_stack([sensors[c] for c in CHANNELS])


def make_loop(obs=None, mask="gyro1,s2", n=8192, **settings):
    obs = obs or Ukf(load_params(), load_tuning())
    events = []
    ring = SampleRing(n)
    loop = EstimationLoop(ring, new_counters(), obs, parse_sensor_set(mask),
                          LoopSettings(**settings), sink=lambda k, p: events.append((k, p)))
    return loop, ring, events


def push_all(ring, sensors, order=None, t_shift=0):
    v = rows(sensors)
    for k in (range(len(sensors)) if order is None else order):
        ring.push(1000 + k, int(sensors["t_ns"][k]) + t_shift, int(sensors["seq"][k]), v[k])


def estimates(events):
    blocks = [p for k, p in events if k == "estimates"]
    return {k: np.concatenate([b[k] for b in blocks]) for k in blocks[0]}


@pytest.mark.parametrize("observer", ["ukf", "pf"])
def test_live_loop_equals_the_whole_run_estimate_bit_for_bit(sensors, observer):
    params = load_params()
    make = (lambda: Ukf(params, load_tuning())) if observer == "ukf" else \
        (lambda: ParticleFilter(params, load_pf_tuning(), 256, 3))
    loop, ring, events = make_loop(make())
    push_all(ring, sensors)
    assert loop.poll() == len(sensors)
    loop.flush()
    live = estimates(events)
    ref = estimate(make(), sensors, parse_sensor_set("gyro1,s2"))
    np.testing.assert_array_equal(live["x"], ref.x)
    np.testing.assert_array_equal(live["P"], ref.P)
    np.testing.assert_array_equal(live["seq"], sensors["seq"])


def test_reordered_samples_within_the_window_are_stepped_in_order(sensors):
    s = sensors[:200]
    order = list(range(200))
    for i in range(10, 190, 20):
        order[i], order[i + 1] = order[i + 1], order[i]
    loop, ring, events = make_loop(reorder_ms=50.0)
    push_all(ring, s, order)
    loop.poll()
    loop.flush()
    np.testing.assert_array_equal(estimates(events)["seq"], s["seq"])
    assert loop.stats["late"] == 0


def test_without_a_window_a_late_sample_is_counted_and_dropped(sensors):
    s = sensors[:200]
    order = list(range(200))
    order[50], order[51] = 51, 50  # 50 arrives after 51: too late once 51 was stepped
    loop, ring, events = make_loop()
    for k in order:  # one poll per arrival, as live
        push_all(ring, s[k:k + 1])
        loop.poll()
    loop.flush()
    seqs = estimates(events)["seq"]
    assert loop.stats["late"] == 1
    assert 50 not in seqs and len(seqs) == 199


def test_dt_comes_from_sensor_time_and_a_gap_is_predicted_across(sensors):
    s = sensors[:400].copy()
    keep = np.r_[0:100, 150:400]  # 50 samples lost: one step of 51 ms
    loop, ring, events = make_loop(mask="all")
    push_all(ring, s[keep])
    loop.poll()
    assert loop.stats["processed"] == len(keep) and loop.stats["restarts"] == 0
    loop.flush()
    est = estimates(events)
    ref = estimate(Ukf(load_params(), load_tuning()), s[keep], parse_sensor_set("all"))
    np.testing.assert_array_equal(est["x"], ref.x)  # estimate() takes dt from t_ns too


def test_a_silence_longer_than_max_gap_restarts_from_the_next_sample(sensors):
    s = sensors[:200].copy()
    s["t_ns"][100:] += 2_000_000_000
    s["seq"][100:] += 2000
    loop, ring, events = make_loop(max_gap_s=1.0)
    push_all(ring, s)
    loop.poll()
    assert loop.stats["restarts"] == 1
    assert any(k == "event" and p["event"] == "restart" for k, p in events)
    assert loop.stats["processed"] == 200


def test_bogus_timestamps_are_dropped_and_a_clock_jump_restarts(sensors):
    s = sensors[:300].copy()
    s["t_ns"][50] += 10**15  # one absurd timestamp
    s["t_ns"][60] -= 10**8   # one that goes backwards
    loop, ring, _ = make_loop()
    push_all(ring, s[:100])
    loop.poll()
    assert loop.stats["bad_time"] == 2 and loop.stats["processed"] == 98
    s["t_ns"][100:] += 10**12  # the sender's clock jumps for good
    push_all(ring, s[100:])
    loop.poll()
    assert loop.stats["restarts"] == 1
    assert loop.stats["bad_time"] == 2 + BAD_TIME_RESTART
    assert loop.stats["processed"] == 98 + 200 - BAD_TIME_RESTART


def test_a_silent_channel_goes_stale_and_comes_back(sensors):
    s = sensors[:600].copy()
    s["gyro1"][100:400] = np.nan
    loop, ring, events = make_loop(sensor_timeout_ms=100.0)
    push_all(ring, s)
    loop.poll()
    ev = [p for k, p in events if k == "event"]
    assert [e["event"] for e in ev] == ["sensor_timeout", "sensor_back"]
    assert ev[0]["channel"] == "gyro1" and 200 <= ev[0]["seq"] <= 212  # checked every 10 ms
    assert 400 <= ev[1]["seq"] <= 412
    assert loop.stats["stale_events"] == 1
    # each channel's count of samples with its value, for the screen's sensor health
    assert loop.seen[2] == 300 and loop.seen[0] == loop.seen[7] == 600


def test_commands_change_the_mask_and_the_observer_from_the_current_estimate(sensors):
    loop, ring, events = make_loop()
    push_all(ring, sensors[:500])
    loop.poll()
    x, P = loop.observer.x.copy(), loop.observer.P.copy()
    pf = ParticleFilter(load_params(), load_pf_tuning(), 512, 1)
    loop.commands.put(UseSensors(parse_sensor_set("all")))
    loop.commands.put(UseObserver(pf, {"observer": "pf", "particles": 512}))
    loop.poll()
    assert loop.mask.all() and loop.observer is pf
    np.testing.assert_allclose(pf.X.mean(axis=0), x, atol=5 * np.sqrt(np.diag(P)).max())
    push_all(ring, sensors[500:1000])
    loop.poll()
    loop.flush()
    est = estimates(events)
    assert est["mask"][-1] == 0b1111 and est["mask"][0] == 0b0110
    kinds = [p["event"] for k, p in events if k == "event"]
    assert kinds == ["sensors", "observer"]


def test_a_full_ring_counts_overflows_and_keeps_the_oldest(sensors):
    ring = SampleRing(16)
    v = rows(sensors)
    ok = [ring.push(k, int(sensors["t_ns"][k]), k, v[k]) for k in range(20)]
    assert ok == [True] * 16 + [False] * 4 and ring.overflows == 4
    assert [int(ring.seq[ring.slot(k)]) for k in range(16)] == list(range(16))
    ring.release(16)
    assert len(ring) == 0 and ring.push(1, 1, 20, v[0])


def feed(loop, ring, sensors, per_poll, recv0=1000):
    """Push the samples (receive times recv0 + k ns) and poll after every ``per_poll`` of
    them (the loop's clock is the last receive time)."""
    v = rows(sensors)
    for k in range(len(sensors)):
        ring.push(recv0 + k, int(sensors["t_ns"][k]), int(sensors["seq"][k]), v[k])
        if (k + 1) % per_poll == 0 or k == len(sensors) - 1:
            loop.poll(now_ns=recv0 + k)
    loop.finish()
    loop.flush()


@pytest.mark.parametrize("observer", ["ukf", "pf"])
def test_runs_of_samples_step_as_one_sample_at_a_time(sensors, observer, monkeypatch):
    """The batch path (a run of due samples in one whole-run call) against one sample per
    poll, on data with what ends a run: a channel silent past its timeout and back, a lost
    sample, a duplicate, a time step that is bad, a gap that restarts the filter, and replayed
    commands. The same steps, estimates (x, P, sigma, NIS, flags, mask) and events."""
    s = sensors[:3000].copy()
    s["gyro1"][300:520] = np.nan  # silent for 220 ms: a timeout and its return
    s["t_ns"][1500] = s["t_ns"][1499]  # a time that does not advance
    s["t_ns"][1700:] += 300_000_000  # the sender's clock jumps: 50 bad times, a restart
    s = np.delete(s, [700, 1201, *range(1900, 2500)])  # two samples lost, then 0.6 s
    s = np.insert(s, 900, s[900])  # a duplicate (late)
    params = load_params()

    def make():
        return Ukf(params, load_tuning()) if observer == "ukf" else \
            ParticleFilter(params, load_pf_tuning(), 256, 3, "serial")

    results, runs = [], []
    for per_poll in (1, 7, 600):
        loop, ring, events = make_loop(make(), max_gap_s=0.5, sensor_timeout_ms=100)
        monkeypatch.setattr(loop_module, "step_batch", lambda lp, k, m, p=per_poll: runs.append(
            (p, m)) or step_batch(lp, k, m))
        loop.schedule = [(1000, UseSensors(parse_sensor_set("all"))),
                         (1100, UseSensors(parse_sensor_set("gyro1,s2")))]
        feed(loop, ring, s, per_poll)
        results.append((estimates(events), [p for k, p in events if k == "event"],
                        dict(loop.stats), loop.calls, loop.seen.tolist()))
    assert not [m for p, m in runs if p == 1]  # one at a time: never a run
    assert sum(m for p, m in runs if p == 600) > 2000  # most of the 2,398 stepped in runs
    one = results[0]
    assert one[2]["restarts"] == 2 and one[2]["bad_time"] == 51 and one[2]["stale_events"] >= 1
    assert any(e["event"] == "sensor_back" for e in one[1])
    for est, ev, stats, calls, seen in results[1:]:
        for name in ("t_ns", "seq", "x", "P", "sigma", "nis", "flags", "mask"):
            assert np.array_equal(est[name], one[0][name], equal_nan=True), name
        assert ev == one[1] and stats == one[2] and calls == one[3] and seen == one[4]


def _one_at_a_time(loop, ring, s):
    for k in range(len(s)):  # one poll per arrival, as live
        push_all(ring, s[k:k + 1])
        loop.poll()
    loop.flush()


def test_a_forged_sequence_far_ahead_is_not_believed_and_no_real_sample_is_lost(sensors):
    """One datagram with a number 50,000 ahead (its time inside the gap rule) between real
    samples: held for the next sample to confirm, which continues the old numbering, so it
    is dropped and counted; every real sample is stepped, none late."""
    s = sensors[:400].copy()
    forged = s[200:201].copy()
    forged["seq"] += 50_000
    forged["t_ns"] = s["t_ns"][199] + 1_000_000
    loop, ring, events = make_loop()
    _one_at_a_time(loop, ring, np.concatenate([s[:200], forged, s[200:]]))
    seqs = estimates(events)["seq"]
    assert seqs.tolist() == s["seq"].tolist()
    assert loop.stats["late"] == 0 and loop.stats["unconfirmed_jumps"] == 1
    s["seq"] += 1_000_000
    low = s[300:301].copy()
    low["seq"] = 0  # a forged restart: far below, unconfirmed too
    loop, ring, events = make_loop()
    _one_at_a_time(loop, ring, np.concatenate([s[:300], low, s[300:]]))
    assert loop.stats["restarts"] == 0 and loop.stats["unconfirmed_jumps"] == 1
    assert estimates(events)["seq"].tolist() == s["seq"].tolist()


def test_a_forged_number_before_the_senders_first_does_not_set_the_numbering(sensors):
    """A datagram 50,000 ahead that arrives before any real sample: the first sample is a
    jump from nothing, held for the next to confirm; the real numbering does not confirm the
    forged one, so it is dropped and every real sample is stepped."""
    s = sensors[:300].copy()
    forged = s[:1].copy()
    forged["seq"] += 50_000
    loop, ring, events = make_loop()
    _one_at_a_time(loop, ring, np.concatenate([forged, s]))
    assert estimates(events)["seq"].tolist() == s["seq"].tolist()
    assert loop.stats["late"] == 0 and loop.stats["unconfirmed_jumps"] == 1


def test_the_numbering_is_taken_back_from_a_jump_two_forged_numbers_confirmed(sensors):
    """Two forged numbers in a row confirm each other and the loop follows them; the real
    numbering goes on below, late, and after LATE_TAKEOVER of its samples in a row the loop
    restarts on it: the forgery costs those samples, not the rest of the run."""
    from appliance.live.loop_sequence import LATE_TAKEOVER

    s = sensors[:600].copy()
    forged = s[200:202].copy()
    forged["seq"] += 50_000
    forged["t_ns"] += 50_000 * 1_000_000  # its time as far ahead: no bad time to drop it
    loop, ring, events = make_loop(reorder_ms=0.0)  # no window: the two are due at once
    _one_at_a_time(loop, ring, np.concatenate([s[:200], forged, s[200:]]))
    seqs = estimates(events)["seq"].tolist()
    back = 200 + LATE_TAKEOVER - 1  # the sample that completes the run is the new first
    assert seqs == [*s["seq"][:200], *forged["seq"], *s["seq"][back:]]
    assert loop.stats["late"] == LATE_TAKEOVER and loop.stats["taken_back"] == 1
    reasons = [p["reason"] for k, p in events if k == "event" and p["event"] == "restart"]
    assert len(reasons) == loop.stats["restarts"] == 2  # the forged gap's, and the way back
    assert "stray" in reasons[-1]


def test_late_samples_scattered_over_a_run_never_take_the_numbering_back(sensors):
    """Reordered samples that come after their window (every 7th one held back 30 samples)
    are late, but they do not go on from each other: no takeover, no restart."""
    s = sensors[:1200]
    order = list(range(len(s)))
    for k in range(10, len(s) - 40, 7):
        order.remove(k)
        order.insert(order.index(k + 30) + 1, k)
    loop, ring, events = make_loop(reorder_ms=0.0)
    for k in order:
        push_all(ring, s[k:k + 1])
        loop.poll()
    loop.flush()
    assert loop.stats["late"] > 100
    assert loop.stats["taken_back"] == 0 and loop.stats["restarts"] == 0


def test_a_real_jump_is_confirmed_by_the_next_sample_and_both_are_stepped(sensors):
    """A sender that skips 300 numbers (an outage) and one that starts over at 0: the next
    sample confirms each, one sample later; nothing is lost."""
    s = sensors[:600].copy()
    s["seq"][300:] += 300
    s["t_ns"][300:] += 300_000_000
    loop, ring, events = make_loop()
    _one_at_a_time(loop, ring, s)
    assert estimates(events)["seq"].tolist() == s["seq"].tolist()
    assert loop.stats["unconfirmed_jumps"] == 0 and loop.stats["late"] == 0
    r = sensors[:600].copy()
    r["seq"] = np.r_[np.arange(200_000, 200_300), np.arange(300)]  # the sender restarted
    loop, ring, events = make_loop()
    _one_at_a_time(loop, ring, r)
    assert loop.stats["restarts"] == 1 and loop.stats["unconfirmed_jumps"] == 0
    assert len(estimates(events)["seq"]) == 600


def test_a_view_from_another_thread_is_never_half_of_one_step():
    """A writer that fills the published state element by element (the measurements, then
    the estimate) under its version: every view taken meanwhile is one step's whole, where
    plain copies catch writes half done."""
    import sys
    import threading
    from types import SimpleNamespace

    from appliance.live.loop_view import consistent_view

    before = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # threads switch as often as they can
    try:
        lp = SimpleNamespace(version=0, t_ns=0, seq=0, started=True, x=np.zeros(4),
                             sigma=np.zeros(4), nis=0.0, flags=0, z=np.zeros(4), u=np.zeros(4),
                             stale=np.zeros(8, bool), seen=np.zeros(8, np.int64))
        loop = SimpleNamespace(published=lp, mask=np.ones(4, bool), observer=None)
        stop = threading.Event()

        def writer():
            k = 0
            while not stop.is_set():
                k += 1
                lp.version += 1
                for a in (lp.z, lp.x, lp.sigma):
                    for i in range(4):
                        a[i] = k
                lp.seq = k
                lp.version += 1

        th = threading.Thread(target=writer)
        th.start()
        torn_plain, views = 0, []
        deadline = time.monotonic() + 20.0
        try:
            # 3000 views at least, and on until a plain copy was caught torn: how soon one
            # is depends on how the scheduler interleaves the threads on a busy machine
            while len(views) < 3000 or (torn_plain == 0 and time.monotonic() < deadline):
                plain = np.concatenate([lp.z, lp.x, lp.sigma])
                torn_plain += int(np.ptp(plain) > 0)
                v = consistent_view(loop)
                views.append(np.concatenate([v.z, v.x, v.sigma, [v.seq]]))
        finally:
            stop.set()
            th.join()
    finally:
        sys.setswitchinterval(before)
    assert all(np.ptp(w) == 0 for w in views)
    assert torn_plain > 0  # the race is real: without the version, copies are torn


def test_a_loop_stuck_in_a_step_is_not_flushed_beside_it(sensors, monkeypatch, caplog):
    """stop() waits for the thread's step; one still running after STOP_WAIT_S is left
    alone (stepping or flushing beside it would race the filter's arrays) and logged."""
    monkeypatch.setattr(loop_module, "STOP_WAIT_S", 0.2)
    loop, ring, events = make_loop()
    push_all(ring, sensors[:50])
    inside, release = threading.Event(), threading.Event()

    class StuckPump:
        calls = 0

        def pump(self):
            self.calls += 1
            if self.calls == 2:  # the 50 samples stepped into part-filled blocks first
                inside.set()
                release.wait(10.0)  # a source that blocks (a driver waiting on a dead bus)

    loop.pump = StuckPump()
    loop.start()
    assert inside.wait(5.0)
    assert loop.samples_block.n == 50  # held in the blocks, not yet handed on
    before = list(events)
    x_before = loop.observer.x.copy()
    with caplog.at_level("ERROR", logger="boomstate.loop"):
        loop.stop()
    assert "did not stop within" in caplog.text
    assert events == before and np.array_equal(loop.observer.x, x_before)  # nothing touched
    release.set()
    loop._thread.join(5.0)
    assert not loop._thread.is_alive()


def test_a_view_does_not_wait_for_a_step_and_shows_the_last_one_whole(sensors):
    """A view taken while a step runs (here: the filter's start, held up on purpose) comes at
    once, with the state the step before published; after the step, that step's state."""
    import threading

    loop, ring, _ = make_loop()
    s = sensors[:50]
    _one_at_a_time(loop, ring, s)
    before = loop.view()
    assert before.seq == int(s["seq"][-1]) and np.all(np.isfinite(before.x))
    entered, release = threading.Event(), threading.Event()
    real = loop.observer.start

    def slow_start(*a):
        entered.set()
        release.wait(5.0)
        real(*a)

    loop.observer.start = slow_start
    loop.started = False  # a reset: the next sample starts the filter afresh
    worker = threading.Thread(target=_one_at_a_time, args=(loop, ring, sensors[50:52]))
    worker.start()
    try:
        assert entered.wait(5.0)
        v = loop.view()  # the step is held inside the start: the view must not wait for it
        assert v.seq == before.seq and np.array_equal(v.x, before.x)
        assert np.array_equal(v.z, before.z) and np.array_equal(v.u, before.u)
    finally:
        release.set()
        worker.join()
    after = loop.view()
    assert after.seq == int(sensors["seq"][51]) and np.array_equal(after.x, loop.x)


def test_the_sample_the_reorder_window_waits_for_is_never_late_when_the_loop_reads_it_late(
        sensors):
    """Sample 11 arrives before 10 and waits for it; the loop is held up and reads 10 only
    6 ms later by its own clock, past the 5 ms window, before it got to step 11: 10 is next
    in line and is stepped first, not dropped as late."""
    s = sensors[:40]
    v = rows(s)
    loop, ring, events = make_loop(reorder_ms=5.0)
    r0 = 10**12
    for k in range(10):
        ring.push(r0 + k * 10**6, int(s["t_ns"][k]), int(s["seq"][k]), v[k])
    loop.poll(now_ns=r0 + 9 * 10**6)
    ring.push(r0 + 10 * 10**6, int(s["t_ns"][11]), int(s["seq"][11]), v[11])
    loop.poll(now_ns=r0 + 10 * 10**6 + 1)  # 11 waits for 10
    ring.push(r0 + 16 * 10**6, int(s["t_ns"][10]), int(s["seq"][10]), v[10])
    loop.poll(now_ns=r0 + 16 * 10**6)  # 10 read 6 ms after 11
    loop.flush()
    assert loop.stats["late"] == 0
    assert estimates(events)["seq"].tolist() == s["seq"][:12].tolist()


def test_a_sample_reordered_right_after_the_first_is_not_late(sensors):
    """The first sample is held for the next to confirm it; where that next one skips a
    number (the link sent 1 after 2), it waits for the missing one in the reorder window."""
    s = sensors[:30]
    order = [0, 2, 1, *range(3, 30)]
    loop, ring, events = make_loop(reorder_ms=5.0)
    for k in order:
        push_all(ring, s[k:k + 1])
        loop.poll(now_ns=1000 + k)
    loop.flush()
    assert loop.stats["late"] == 0
    assert estimates(events)["seq"].tolist() == s["seq"].tolist()


def test_a_sample_the_loop_was_too_busy_to_read_is_not_late(sensors):
    """The loop reads 0-9 and 11 (the link sent 10 after 11), then its filter's start holds it
    up 20 ms, past the 5 ms window: 10 came within the window but waits unread in the socket.
    The window runs on the time the loop's read began, so 11 still waits and 10 is stepped
    first (on the loop's own clock 11 was due, and 10 was dropped as late)."""
    import time

    s = sensors[:40]
    v = rows(s)
    loop, ring, events = make_loop(reorder_ms=5.0)
    obs, start = loop.observer, loop.observer.start

    def slow_start(*a):
        time.sleep(0.02)  # the start from the pressures takes tens of ms
        return start(*a)

    obs.start = slow_start
    batches = [[*range(10), 11], [10], list(range(12, 40))]
    fed = threading.Event()

    class Socket:  # a pumped source: reads what came, stamped at its read
        def pump(self):
            if batches:
                for k in batches.pop(0):
                    ring.push(time.monotonic_ns(), int(s["t_ns"][k]), int(s["seq"][k]), v[k])
            else:
                fed.set()
            return True

    loop.pump = Socket()
    loop.start()
    assert fed.wait(5.0)
    loop.stop()
    assert loop.stats["late"] == 0
    assert estimates(events)["seq"].tolist() == s["seq"].tolist()
