"""`boomstate demo`: the digital twin, the appliance and the terminal UI in one command.

The appliance and the twin run as their own processes (as on a real crane: the service, the
sensors, and an operator's terminal), the UI in this one; quitting the UI stops the others.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from appliance import __version__
from appliance.cli.args import twin_args, twin_flags, twin_settings
from appliance.core.errors import BoomstateError
from appliance.core.framing import ControlClient
from appliance.replay.player import free_udp_port


def _stop(proc: subprocess.Popen | None, timeout: float = 10.0) -> None:
    if proc is None or proc.poll() is not None:
        return
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


#: after a hang-up: the children get this long to stop (the appliance finishes its
#: recording), then the UI this long more to end by itself before the process is ended for
#: it (a Textual app on a terminal that is gone may never get through its shutdown: one in
#: three did not, at a hang-up during its start)
CHILDREN_STOP_S, UI_END_S = 10.0, 2.0


def _exit_later(children: list[subprocess.Popen], code: int) -> None:
    t0 = time.monotonic()
    for p in children:
        try:
            p.wait(max(CHILDREN_STOP_S - (time.monotonic() - t0), 0.1))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
    time.sleep(UI_END_S)
    os._exit(code)


def twin_command(port: int, twin: list[str], duration: float | None) -> list[str]:
    """The twin's process: the work cycle over UDP to the appliance's port, repeated for
    ``duration`` s (None: until stopped), with the twin's flags ``twin`` (args.twin_flags)."""
    return [sys.executable, "-m", "appliance.cli", "sim", "--udp", f"127.0.0.1:{port}",
            "--duration", repr(float(duration)) if duration else "1e6", *twin]


def run_demo(directory: Path | None, sensors: str = "gyro1,s2", observer: str = "ukf",
             twin_argv: list[str] | None = None, duration: float | None = None) -> int:
    """The appliance, the twin (its flags ``twin_argv``, args.twin_flags; played for
    ``duration`` s, None: until the UI quits) and the UI."""
    from tui.app import BoomstateTui

    d = directory or Path(tempfile.mkdtemp(prefix="boomstate-demo-"))
    d.mkdir(parents=True, exist_ok=True)
    port, sock = free_udp_port(), str(d / "control.sock")
    app = BoomstateTui(sock)
    children: list[subprocess.Popen] = []  # the twin, the appliance: in the order to stop
    ui = {"running": False}

    def hang_up(signum, frame):
        """The terminal went away (an ssh connection dropped: SIGHUP) or a stop was asked
        (SIGTERM). The appliance and the twin run in sessions of their own, where the signal
        does not reach them: they are told to stop now (a UI on a terminal that is gone may
        not get as far as the finally below, which waits for them), then the UI ends: at its
        event loop's next turn (never from inside Textual's code, which this handler may
        interrupt anywhere), and the process soon after its children whatever happens."""
        for p in children:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        if not ui["running"]:
            raise SystemExit(128 + signum)  # still in this function's own code
        app.stop_soon()
        threading.Thread(target=_exit_later, args=(children, 128 + signum), daemon=True,
                         name="hang-up").start()

    before = {s: signal.signal(s, hang_up) for s in (signal.SIGHUP, signal.SIGTERM)}
    log, twin_log = (d / "appliance.log").open("w"), (d / "twin.log").open("w")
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
        children.append(appliance)
        try:
            ControlClient.when_up(sock, appliance, timeout=600).close()
        except (ConnectionError, TimeoutError) as e:
            raise BoomstateError(f"{e}: see {d / 'appliance.log'}") from None
        twin = subprocess.Popen(twin_command(port, twin_argv or [], duration),
                                stdout=subprocess.DEVNULL, stderr=twin_log, env=env,
                                start_new_session=True)
        children.insert(0, twin)
        ui["running"] = True
        app.run()
    finally:
        _stop(twin)
        _stop(appliance)
        log.close()
        twin_log.close()
        for sig, handler in before.items():
            signal.signal(sig, handler)
    print(f"boomstate demo: stopped; the recording is in {d / 'recordings'}")
    return 0


def cmd_demo(a: argparse.Namespace) -> int:
    if a.report:
        return _demo_report(a)
    twin_settings(a)  # a bad condition file or flag is named here, before anything starts
    flags = twin_flags(a)
    if flags:
        print(f"boomstate demo: the twin with {' '.join(flags)}", flush=True)
    return run_demo(Path(a.dir) if a.dir else None, a.sensors, a.observer, flags, a.duration)


def _demo_report(a: argparse.Namespace) -> int:
    """The batch demo: simulate the cycle, record it, estimate it, report (no terminal UI)."""
    from appliance.cli.demo_report import demo_report
    from appliance.cli.estimate import format_report
    from appliance.offline import run_estimate
    from appliance.recording.files import save
    from appliance.recording.simulation import simulated_recording
    from observers.model.params import load_params

    out_dir = Path(a.dir) if a.dir else Path(tempfile.mkdtemp(prefix="boomstate-demo-"))
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "demo.mcap"
    params = load_params(a.params)  # the twin's crane, as `sim --params` takes it
    print(f"boomstate {__version__}: simulating the 40 s work cycle on the digital twin ...")
    t0 = time.perf_counter()
    rec = simulated_recording(twin_settings(a), params)
    save(path, rec)
    print(f"  simulated and recorded in {time.perf_counter() - t0:.2f} s: {path}\n")
    print(demo_report(rec, params))
    for sensors, label in (("gyro1,s2", "the paper's hard set: main boom rate and jib cylinder "
                                        "measured; main boom angle and jib rate estimated"),
                           ("all", "all four channels")):
        out = out_dir / f"estimate-{sensors.replace(',', '-')}.csv"
        print(f"\nEstimating with the UKF, {label} ...")
        print(format_report(str(path), run_estimate(path, sensors, out)))
        print(f"  estimates written to {out}")
    return 0


def register(sub) -> None:
    sp = sub.add_parser("demo", help="the twin, the appliance and the terminal UI, together")
    twin_args(sp)
    sp.add_argument("--dir", help="where to keep the recording (default: a temporary folder)")
    sp.add_argument("--sensors", default="gyro1,s2", help="measured channels at the start")
    sp.add_argument("--observer", choices=["ukf", "pf"], default="ukf")
    sp.add_argument("--report", action="store_true",
                    help="no UI: simulate the cycle, record, estimate and report")
    sp.set_defaults(func=cmd_demo)
