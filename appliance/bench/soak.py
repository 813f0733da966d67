"""``boomstate bench --soak``: a long run of the live appliance against a faulty link and a
fuzzing client, and whether it held.

`boomstate run` in its own process, recording, fed the twin at 1 kHz over loopback UDP with
the link's faults (loss, reordering, duplicates); a client sends random control frames
(appliance.bench.fuzz) the whole time, reconnecting where the appliance ends a connection;
a probe in its own process times the status twice a second; the appliance's resident
memory and open descriptors are sampled every few seconds from /proc. At the end: did it
crash, was every sample that arrived estimated, how much did memory and descriptors grow.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from appliance.bench.fuzz import fuzz_one
from appliance.bench.live import _settle
from appliance.bench.status_probe import StatusProbe
from appliance.core.framing import ControlClient
from appliance.replay.player import LinkFaults, Player, free_udp_port, udp_sender
from drivers.twin.source import TwinSettings

#: the link of the soak: 1% of datagrams lost, 1% sent after the next one, 1% sent twice
SOAK_FAULTS = LinkFaults(loss=0.01, reorder=0.01, duplicate=0.01, seed=17)
#: the appliance's wait for a missing sample (loop.reorder_ms; 0 by default, where a
#: datagram sent after its successor is late): the link holds one back by one period
REORDER_MS = 5.0
#: memory and descriptors are compared from this long after the start, or a sixth of a
#: shorter soak: until then kernels load, buffers fill, the fuzz builds its first particle
#: filters and the first recording (10 minutes) rotates (an hour's soak grew 12 MB in its
#: first ten minutes, then under 1 MB in the next ten)
WARM_S = 600.0
RSS_GROWTH_MB = 5.0
PROBE_S, SAMPLE_S = 0.5, 5.0


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def _fds(pid: int) -> int:
    return len(os.listdir(f"/proc/{pid}/fd"))


class _Fuzzer(threading.Thread):
    """Random frames at ``rate_hz`` over a few connections; a connection the appliance ends
    (a frame that is not a map, a rate limit) is opened again."""

    def __init__(self, sock: str, rate_hz: float, stop: threading.Event, seed: int = 20261218):
        super().__init__(name="soak-fuzz", daemon=True)
        self.path, self.rate_hz, self.stop_event = sock, rate_hz, stop
        self.r = random.Random(seed)
        self.sent = self.reconnects = 0

    def run(self) -> None:
        clients = [ControlClient(self.path) for _ in range(4)]
        try:
            while not self.stop_event.wait(1.0 / self.rate_hz):
                self.reconnects += fuzz_one(clients, self.sent % len(clients), self.r,
                                            self.sent, self.path, read_replies=True)
                self.sent += 1
        finally:
            for c in clients:
                c.close()


class _Probe(threading.Thread):
    """The status twice a second, timed from a process of its own (StatusProbe); the
    appliance's memory and descriptors sampled here."""

    def __init__(self, sock: str, pid: int, stop: threading.Event):
        super().__init__(name="soak-probe", daemon=True)
        self.path, self.pid, self.stop_event = sock, pid, stop
        self.samples: list[tuple[float, float, int]] = []  # (t, RSS MB, fds)
        self.status: StatusProbe | None = None

    @property
    def latency_s(self) -> list[float]:
        return self.status.latency_s if self.status else []

    @property
    def failures(self) -> int:
        return self.status.failures if self.status else 0

    def run(self) -> None:
        self.status = StatusProbe(self.path, PROBE_S)
        t0 = time.monotonic()
        try:
            while not self.stop_event.wait(SAMPLE_S):
                self.samples.append((time.monotonic() - t0, _rss_mb(self.pid),
                                     _fds(self.pid)))
        finally:
            self.status.close()


def _growth(samples: list[tuple[float, float, int]], end: tuple[float, float, int],
            warm_s: float) -> tuple[float, int]:
    """RSS (MB) and descriptors at the end less at the first sample after warm_s."""
    warm = [s for s in samples if s[0] >= warm_s] or samples or [end]
    return end[1] - warm[0][1], end[2] - warm[0][2]


def bench_soak(duration_s: float = 3600.0, fuzz_hz: float = 50.0,
               faults: LinkFaults = SOAK_FAULTS, observer: str = "ukf",
               say=None) -> dict:
    """The soak; returns its figures and checks (``ok``: every check held). say(line): a
    line of progress once a minute."""
    say = say or (lambda line: None)
    with tempfile.TemporaryDirectory(prefix="boomstate-soak-") as tmp:
        port = free_udp_port()
        sock, rec_dir = f"{tmp}/control.sock", Path(tmp) / "rec"
        config = Path(tmp) / "boomstate.toml"  # a reorder window that covers the link's
        config.write_text(f"[loop]\nreorder_ms = {REORDER_MS:g}\n")
        cmd = [sys.executable, "-m", "appliance.cli", "run", "--udp", f"127.0.0.1:{port}",
               "--socket", sock, "--record", str(rec_dir), "--observer", observer,
               "--sensors", "gyro1,s2", "--config", str(config)]
        err_path = Path(tmp) / "stderr.txt"  # a file, not a pipe: an undrained pipe fills
        err_file = err_path.open("w")  # and the appliance's logging blocks on it
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err_file)
        stop = threading.Event()
        try:
            client = ControlClient.when_up(sock, proc)
            probe, fuzzer = _Probe(sock, proc.pid, stop), _Fuzzer(sock, fuzz_hz, stop)
            send, close, _ = udp_sender(f"127.0.0.1:{port}", single_float=True)
            sender = _SendTimes(send)
            player = Player(TwinSettings(), sender, 1, faults)
            probe.start()
            fuzzer.start()
            t0 = time.monotonic()
            ticker = threading.Thread(target=_tick, args=(say, t0, duration_s, stop, proc),
                                      daemon=True)
            ticker.start()
            player.play(duration_s, stop=lambda: proc.poll() is not None)
            stop.set()
            fuzzer.join(10)
            probe.join(10)
            close()
            delivered = player.sent - player.duplicated
            snap = _settle(client, delivered) if proc.poll() is None else {}
            time.sleep(1.0)  # the fuzz clients' connections closed on the appliance's side
            alive = proc.poll() is None
            end = (time.monotonic() - t0, _rss_mb(proc.pid), _fds(proc.pid)) if alive \
                else (0.0, float("nan"), 0)
            client.close()
        finally:
            stop.set()
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            err_file.close()
            err = err_path.read_text(errors="replace")
        return _soak_report(duration_s, alive, proc.returncode, err, player, delivered, snap,
                            probe, fuzzer, end, rec_dir if rec_dir.exists() else None, sender)


def _tick(say, t0: float, duration_s: float, stop: threading.Event, proc) -> None:
    while not stop.wait(60.0):
        say(f"  soak: {time.monotonic() - t0:5.0f} of {duration_s:.0f} s, appliance "
            f"{'running' if proc.poll() is None else 'ENDED'}, RSS {_rss_mb(proc.pid):.1f} MB"
            if proc.poll() is None else "  soak: the appliance ended")


def _soak_report(duration_s, alive, returncode, err, player, delivered, snap, probe, fuzzer,
                 end, rec_dir, sender) -> dict:
    c = snap.get("counters", {})
    loop = snap.get("loop", {})
    processed = int(loop.get("processed", 0))
    late = int(c.get("late", 0))
    lat = np.array(probe.latency_s or [np.nan]) * 1e3
    warm_s = min(WARM_S, duration_s / 6.0)
    rss_growth, fd_growth = _growth(probe.samples, end, warm_s)
    first_growth, _ = _growth(probe.samples, end, min(60.0, warm_s))
    recorded, late_seqs = _recorded(rec_dir) if rec_dir is not None else (0, [])
    # late by the link: the twin's side sent it more than the reorder window after the
    # later-numbered datagram the appliance then stepped first
    held = sender.held_past_window
    held_by_link = sum(1 for q in late_seqs if q in held)
    r = {
        "duration_s": duration_s, "link": vars(player.faults),
        "datagrams_sent": player.sent, "lost_on_link": player.lost,
        "duplicated_on_link": player.duplicated, "reordered_on_link": player.reordered,
        "delivered_samples": delivered, "estimated": processed, "recorded_estimates": recorded,
        "late": late, "duplicates_dropped": int(c.get("duplicates", 0)),
        "late_held_by_link": held_by_link,
        "sent_past_the_window_ms": [round(held[q], 2) for q in late_seqs if q in held][:100],
        "fuzz_frames": fuzzer.sent, "fuzz_reconnects": fuzzer.reconnects,
        "status_answers": len(probe.latency_s), "status_failures": probe.failures,
        "status_p50_ms": float(np.nanpercentile(lat, 50)),
        "status_p99_ms": float(np.nanpercentile(lat, 99)), "status_max_ms": float(np.nanmax(lat)),
        "warm_s": warm_s, "rss_growth_mb": rss_growth, "fd_growth": fd_growth,
        "rss_growth_after_first_minute_mb": first_growth,
        "rss_per_minute_mb": [round(m, 2) for t, m, _ in probe.samples
                              if int(t) % 60 < SAMPLE_S],
        "rss_end_mb": end[1], "fds_end": end[2],
        "alive_at_end": alive, "exit_code": returncode,
        # where samples went that were not estimated: the source's and the loop's counters
        "counters": c, "loop": loop, "ring_overflows": snap.get("ring_overflows", 0),
        "stderr_tail": (err or "")[-2000:],
    }
    r["checks"] = {
        "no crash (alive to the end, exit 0 on SIGTERM)": alive and returncode == 0,
        # a sample the link held past the reorder window is late by design (loop.reorder_ms)
        "every sample that arrived in its window estimated":
            processed + late == delivered and late == held_by_link,
        "every estimate recorded": recorded == processed,
        "status always answered": probe.failures == 0 and bool(probe.latency_s),
        f"RSS growth <= {RSS_GROWTH_MB:g} MB": rss_growth <= RSS_GROWTH_MB,
        "no descriptor growth": fd_growth <= 0,
    }
    r["ok"] = all(r["checks"].values())
    return r


def _recorded(rec_dir: Path) -> tuple[int, list[int]]:
    """The estimates the recordings hold, and the samples they hold without one (late)."""
    from appliance.recording.files import open_recording

    seqs, est = [], []
    for f in sorted(rec_dir.glob("*.mcap")):
        rec = open_recording(f).as_received()
        seqs.append(np.asarray(rec.samples["seq"], np.int64))
        est.append(np.asarray(rec.estimates["seq"], np.int64))
    if not seqs:
        return 0, []
    done = np.concatenate(est)
    return len(done), np.setdiff1d(np.concatenate(seqs), done).tolist()


class _SendTimes:
    """The twin's send, timed: each datagram sent after a later-numbered one (the link held
    it back) with how long after that one it went out. Past the appliance's reorder window
    it is late by design; within it a late one is the appliance's fault."""

    def __init__(self, send):
        self._send, self.last_seq, self.last_ns = send, -1, 0
        self.held_past_window: dict[int, float] = {}  # seq -> ms after its successor

    def __call__(self, seq, t_ns, values) -> None:
        self._send(seq, t_ns, values)
        now = time.monotonic_ns()
        if seq < self.last_seq and (now - self.last_ns) / 1e6 > REORDER_MS:
            self.held_past_window[int(seq)] = (now - self.last_ns) / 1e6
        if seq > self.last_seq:
            self.last_seq, self.last_ns = seq, now


def format_soak(r: dict) -> str:
    f = r["link"]
    lines = [
        f"boomstate bench --soak: {r['duration_s']:.0f} s at 1 kHz, link loss {f['loss']:.0%}, "
        f"reorder {f['reorder']:.0%} (reorder_ms {REORDER_MS:g}), duplicates "
        f"{f['duplicate']:.0%}; a fuzzing client "
        f"({r['fuzz_frames']:,} frames, {r['fuzz_reconnects']:,} connections ended and opened "
        "again)",
        f"  samples delivered {r['delivered_samples']:,}, estimated {r['estimated']:,}, "
        f"recorded {r['recorded_estimates']:,}, late {r['late']:,} (of them sent by the twin's "
        f"side past the {REORDER_MS:g} ms window: {r['late_held_by_link']:,}, "
        f"{', '.join(f'{a:g}' for a in r['sent_past_the_window_ms'][:8]) or '-'} ms after "
        "their successors); on the link: lost "
        f"{r['lost_on_link']:,}, duplicated {r['duplicated_on_link']:,} (dropped as such "
        f"{r['duplicates_dropped']:,}), reordered {r['reordered_on_link']:,}",
        f"  status answered {r['status_answers']:,} times: p50 {r['status_p50_ms']:.2f} ms, "
        f"p99 {r['status_p99_ms']:.2f} ms, max {r['status_max_ms']:.1f} ms",
        f"  memory {r['rss_end_mb']:.1f} MB at the end: {r['rss_growth_mb']:+.2f} MB since "
        f"{r['warm_s']:.0f} s, {r['rss_growth_after_first_minute_mb']:+.2f} MB since the first "
        f"minute; descriptors {r['fds_end']} ({r['fd_growth']:+d})",
        *[f"  {'ok  ' if v else 'FAIL'} {k}" for k, v in r["checks"].items()],
    ]
    if not r["ok"] and r["stderr_tail"]:
        lines += ["  the appliance's stderr, last lines:", r["stderr_tail"]]
    return "\n".join(lines)
