"""`boomstate demo`: the digital twin, the appliance and the terminal UI in one command.

The appliance and the twin run as their own processes (as on a real crane: the service, the
sensors, and an operator's terminal), the UI in this one; quitting the UI stops the others.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

from appliance.errors import BoomstateError
from appliance.framing import ControlClient


def free_udp_port() -> int:
    """A UDP port on the loopback that nothing uses right now."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _stop(proc: subprocess.Popen | None, timeout: float = 10.0) -> None:
    if proc is None or proc.poll() is not None:
        return
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def run_demo(directory: Path | None, sensors: str = "gyro1,s2", observer: str = "ukf") -> int:
    from tui.app import BoomstateTui

    d = directory or Path(tempfile.mkdtemp(prefix="boomstate-demo-"))
    d.mkdir(parents=True, exist_ok=True)
    port, sock = free_udp_port(), str(d / "control.sock")
    log = (d / "appliance.log").open("w")
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    py = [sys.executable, "-m", "appliance.cli"]
    appliance = twin = None
    try:
        print(f"boomstate demo: starting the appliance (recording into {d / 'recordings'}; "
              "the first start compiles the kernels, a minute or two) ...", flush=True)
        appliance = subprocess.Popen(
            py + ["run", "--udp", f"127.0.0.1:{port}", "--socket", sock, "--record",
                  str(d / "recordings"), "--sensors", sensors, "--observer", observer],
            stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True)
        try:
            ControlClient.when_up(sock, appliance, timeout=600).close()
        except (ConnectionError, TimeoutError) as e:
            raise BoomstateError(f"{e}: see {d / 'appliance.log'}") from None
        twin = subprocess.Popen(py + ["sim", "--udp", f"127.0.0.1:{port}", "--duration", "1e6"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
                                start_new_session=True)
        BoomstateTui(sock).run()
    finally:
        _stop(twin)
        _stop(appliance)
        log.close()
    print(f"boomstate demo: stopped; the recording is in {d / 'recordings'}")
    return 0
