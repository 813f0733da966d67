"""Helpers for tests that run the appliance as a user does: a `boomstate run` process."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from appliance.core.channels import CHANNELS
from appliance.core.framing import ControlClient
from appliance.replay.player import free_udp_port
from drivers.twin.source import TwinSettings, TwinSource
from drivers.udp.wire import encode


class RunningAppliance:
    """`boomstate run` on a free UDP port, recording into ``tmp/rec``."""

    def __init__(self, tmp: Path, *args: str, prefix: tuple[str, ...] = ()):
        """prefix: a command to run it under (strace ...)."""
        self.port = free_udp_port()
        self.sock_path = str(tmp / "control.sock")
        self.rec_dir = tmp / "rec"
        self.log = (tmp / "run.log").open("w+")
        cmd = [*prefix, sys.executable, "-m", "appliance.cli", "run", "--udp",
               f"127.0.0.1:{self.port}", "--socket", self.sock_path, "--record",
               str(self.rec_dir), *args]
        self.proc = subprocess.Popen(cmd, stdout=self.log, stderr=subprocess.STDOUT,
                                     env={**os.environ, "PYTHONUNBUFFERED": "1"})
        self.client = self._connect()
        self.tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def _connect(self, timeout: float = 240.0) -> ControlClient:
        try:
            return ControlClient.when_up(self.sock_path, self.proc, timeout)
        except (ConnectionError, TimeoutError) as e:
            raise RuntimeError(f"{e}: {self.output()}") from None

    def output(self) -> str:
        if self.log.closed:
            return self.text
        self.log.flush()
        self.log.seek(0)
        return self.log.read()

    def send(self, data: bytes) -> None:
        self.tx.sendto(data, ("127.0.0.1", self.port))

    def snapshot(self) -> dict:
        return self.client.request("snapshot")["snapshot"]

    def wait_processed(self, n: int, timeout: float = 20.0) -> dict:
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            s = self.snapshot()
            if s["loop"]["processed"] >= n:
                return s
            time.sleep(0.05)
        raise TimeoutError(f"processed {s['loop']['processed']} of {n}")

    def stop(self, sig=signal.SIGTERM, timeout: float = 20.0) -> int:
        self.client.close()
        self.proc.send_signal(sig)
        rc = self.proc.wait(timeout)
        self.tx.close()
        self.text = self.output()
        self.log.close()
        return rc

    def recording(self) -> Path:
        files = sorted(self.rec_dir.glob("*.mcap"))
        assert len(files) == 1, files
        return files[0]


def appliance_here(tmp: Path):
    """An appliance in this process (its threads started) on a free UDP port, recording into
    ``tmp/r``, its control socket ``tmp/c.sock``; (the appliance, its port)."""
    from appliance.config import load_config
    from appliance.live.runtime import Appliance
    from appliance.live.sdnotify import Notifier

    port = free_udp_port()
    cfg = load_config(None, {"input.udp": f"127.0.0.1:{port}", "record.dir": str(tmp / "r"),
                             "control.socket": str(tmp / "c.sock")})
    app = Appliance(cfg, Notifier({}))
    app.start()
    return app, port


class UdpTo:
    """What send_paced needs of an appliance: send(bytes) to its UDP port on this machine."""

    def __init__(self, port: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.port = port

    def send(self, data: bytes) -> None:
        self.sock.sendto(data, ("127.0.0.1", self.port))

    def close(self) -> None:
        self.sock.close()


def twin_samples(n: int, seed: int = 1):
    s, _ = TwinSource(TwinSettings(seed=seed)).read(n)
    return s, np.column_stack([s[c] for c in CHANNELS])


def send_paced(app: RunningAppliance, s, vals, start: int, stop: int, rate_hz=1000.0,
               batch: int = 1) -> None:
    """Samples start..stop at ``rate_hz`` (batches of ``batch``), as a sensor would."""
    t0 = time.monotonic()
    for k in range(start, stop, batch):
        j = min(k + batch, stop)
        data = (encode(int(s["seq"][k]), int(s["t_ns"][k]), vals[k], True) if j - k == 1
                else encode(int(s["seq"][k]), s["t_ns"][k:j], vals[k:j], True))
        app.send(data)
        due = t0 + (j - start) / rate_hz
        while time.monotonic() < due:
            time.sleep(0.0002)
