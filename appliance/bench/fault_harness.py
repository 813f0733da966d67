"""The harness of ``boomstate bench --faults``: `boomstate run` in its own process, recording,
fed the twin at 1 kHz over loopback UDP (or CAN), and what a row reads back from it."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from appliance.bench.soak import _rss_mb
from appliance.bench.status_probe import ask_status
from appliance.core.framing import ControlClient
from appliance.replay.player import LinkFaults, Player, free_udp_port, udp_sender
from drivers.twin.source import TwinSettings

#: every appliance a row started: what a row that raised left running is stopped after it
STARTED: list = []


def stop_left_running() -> None:
    """Stop every appliance a row started and did not finish (a row that raised)."""
    while STARTED:
        app = STARTED.pop()
        app.client.close()
        if app.proc.poll() is None:
            app.proc.kill()
            app.proc.wait(30)
        app.err.close()


class LiveAppliance:
    """`boomstate run` in its own process with ``config`` (TOML lines) and a recording."""

    def __init__(self, tmp: Path, config: str = "", rec_dir: Path | None = None,
                 can: str | None = None):
        self.tmp, self.port = tmp, free_udp_port()
        self.sock, self.rec_dir = str(tmp / "control.sock"), rec_dir or tmp / "rec"
        cfg = tmp / "boomstate.toml"
        cfg.write_text(f"[loop]\nreorder_ms = 5\n[record]\nflush_s = 0.2\n{config}")
        self.err = (tmp / "stderr.txt").open("w")
        source = ["--can", can] if can else ["--udp", f"127.0.0.1:{self.port}"]
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "appliance.cli", "run", *source, "--socket", self.sock,
             "--record", str(self.rec_dir), "--sensors", "gyro1,s2", "--config", str(cfg)],
            stdout=subprocess.DEVNULL, stderr=self.err)
        STARTED.append(self)
        self.client = ControlClient.when_up(self.sock, self.proc)
        self.rss0 = _rss_mb(self.proc.pid)
        self.sent_seqs: set[int] = set()
        self.last_seq = self.last_t = 0

    def feed(self, seconds: float, key: bytes | None = None) -> threading.Thread:
        """The twin for ``seconds`` at 1 kHz, on a thread (joined by the caller)."""
        send, close, _ = udp_sender(f"127.0.0.1:{self.port}", single_float=True, key=key)

        def sent(seq, t_ns, values):
            send(seq, t_ns, values)
            self.sent_seqs.add(seq)
            self.last_seq, self.last_t = seq, int(t_ns[-1])

        def play():
            Player(TwinSettings(), sent, 1, LinkFaults()).play(seconds)
            close()

        th = threading.Thread(target=play, name="faults-feed", daemon=True)
        th.start()
        return th

    def answers(self) -> float | None:
        """Seconds a fresh client waits for the status; None if no answer."""
        return ask_status(self.sock)

    def recording(self) -> dict:
        return self.client.request("snapshot")["snapshot"]["recording"]

    def finish(self) -> dict:
        """Stop the appliance; what a row reports besides its own figures."""
        alive = self.proc.poll() is None and self.answers() is not None
        rss = _rss_mb(self.proc.pid) if self.proc.poll() is None else float("nan")
        self.client.close()
        self.proc.terminate()
        code = self.proc.wait(60)
        self.err.close()
        got, estimated, rows, latency = recorded(self.rec_dir)
        return {"survived": alive and code == 0, "lost": len(self.sent_seqs - got),
                "not_estimated": len((self.sent_seqs & got) - estimated), "recorded": rows,
                "rss_growth_mb": rss - self.rss0,
                "latency_p99_us": float(np.percentile(latency, 99)) if latency.size else None}


def whole(out: dict) -> bool:
    """A row's appliance survived, and every sample the twin sent is recorded and estimated."""
    return bool(out["survived"]) and out["lost"] == 0 and out["not_estimated"] == 0


def recorded(d: Path) -> tuple[set[int], set[int], int, np.ndarray]:
    """The sample numbers the recordings in ``d`` hold, those they hold an estimate of, how
    many samples, and the estimates' latencies."""
    from appliance.recording.files import open_recording

    seqs: set[int] = set()
    estimated: set[int] = set()
    lat, rows = [], 0
    for f in sorted(d.glob("*.mcap")) if d.exists() else []:
        try:
            rec = open_recording(f).as_received()
        except Exception:  # noqa: BLE001 (a file the fault cut off reads as far as it goes)
            continue
        seqs.update(int(s) for s in rec.samples["seq"])
        estimated.update(int(s) for s in rec.estimates["seq"])
        rows += len(rec.samples["seq"])
        lat.append(np.asarray(rec.estimates["latency_us"], dtype=np.float64))
    return seqs, estimated, rows, np.concatenate(lat) if lat else np.zeros(0)


def until(cond, timeout: float) -> float | None:
    t = time.monotonic()
    while time.monotonic() - t < timeout:
        if cond():
            return time.monotonic() - t
        time.sleep(0.05)
    return None
