"""``boomstate bench --live``: the twin in real time into a running appliance, then the figures.

UDP: `boomstate run` in its own process, the twin played to it over loopback by this one; the
appliance's CPU time comes from /proc. CAN: python-can's virtual bus lives inside one process,
so the appliance runs here and the twin plays from a thread whose own CPU time is taken off
the process's. Latency (receipt to estimate) and deadline misses
come from the recording, which holds every step's latency.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
import tty
from pathlib import Path

import numpy as np

from appliance.core.framing import ControlClient
from appliance.recording.files import open_recording
from appliance.replay.player import Player, free_tcp_port, free_udp_port, udp_sender
from drivers.twin.source import TwinSettings

TICK = os.sysconf("SC_CLK_TCK")


def _cpu_s(stat_path: str) -> float:
    fields = Path(stat_path).read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK  # utime + stime


def _settle(client: ControlClient, expect: int, timeout: float = 10.0) -> dict:
    t0 = time.monotonic()
    while True:
        snap = client.request("snapshot")["snapshot"]
        if snap["loop"]["processed"] >= expect or time.monotonic() - t0 > timeout:
            return snap
        time.sleep(0.05)


def _report(path: str, observer: str, duration_s: float, sent: int, snap: dict, cpu_s: float,
            rec_dir: Path, recorder_cpu0: float) -> dict:
    files = sorted(rec_dir.glob("*.mcap"))
    rec = open_recording(files[-1]).as_received()
    lat = rec.estimates["latency_us"].astype(np.float64)
    size = sum(f.stat().st_size for f in files)
    c = snap["counters"]
    # what the source accepted (into the ring, or turned away by a full ring), less what the
    # loop dropped on purpose (late, bad time), is what must have been estimated
    arrived = snap["ring_pushed"] + snap["ring_overflows"]
    dropped = c["late"] + snap["loop"]["bad_time"] + snap["loop"]["waiting"]
    return {
        "path": path, "observer": observer, "duration_s": duration_s, "sent": sent,
        "arrived": arrived, "estimated": len(rec.estimates["seq"]),
        "lost_in_appliance": arrived - dropped - len(rec.estimates["seq"]),
        "latency_p50_us": float(np.percentile(lat, 50)),
        "latency_p99_us": float(np.percentile(lat, 99)),
        "latency_max_us": float(lat.max()),
        "deadline_misses": int(np.count_nonzero(lat > 1000)),
        "compute_p50_us": snap["timing"]["compute_p50_us"],
        "compute_p99_us": snap["timing"]["compute_p99_us"],
        "cpu_percent_of_one_core": 100.0 * cpu_s / duration_s,
        # the recorder thread's own CPU time over the run (its time.thread_time)
        "recorder_cpu_percent_of_one_core":
            100.0 * (snap["recording"]["cpu_s"] - recorder_cpu0) / duration_s,
        "recording_mb_per_min": size / 1e6 / (duration_s / 60.0),
        "counters": c,
    }


def bench_live_udp(duration_s: float = 60.0, observer: str = "ukf", particles: int = 1024,
                   batch: int = 1, foxglove: bool = False, tui: bool = False) -> dict:
    """The UDP path; foxglove: with `run --foxglove` and a client subscribed to every
    channel (appliance.bench.foxglove_client); tui: with the terminal UI attached at 120x40
    (appliance.bench.tui_client), its CPU share and redraw rate."""
    with tempfile.TemporaryDirectory(prefix="boomstate-bench-") as tmp:
        port = free_udp_port()
        sock, rec_dir = f"{tmp}/control.sock", Path(tmp) / "rec"
        cmd = [sys.executable, "-m", "appliance.cli", "run", "--udp", f"127.0.0.1:{port}",
               "--socket", sock, "--record", str(rec_dir), "--observer", observer,
               "--sensors", "gyro1,s2"]
        if observer == "pf":
            cmd += ["--particles", str(particles)]
        view_port = free_tcp_port() if foxglove else None
        if foxglove:
            cmd += ["--foxglove", str(view_port)]
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        viewer = None
        try:
            client = ControlClient.when_up(sock, proc)
            if foxglove:  # a process of its own, as a Foxglove window would be
                viewer = subprocess.Popen([sys.executable, "-m", "appliance.bench.foxglove_client",
                                           str(view_port)], stdout=subprocess.PIPE, text=True)
                viewer.stdout.readline()  # connected
                time.sleep(1.0)  # subscribed to what the server advertised
            if tui:  # its own process, as `boomstate tui` over ssh is
                viewer = subprocess.Popen([sys.executable, "-m", "appliance.bench.tui_client",
                                           sock], stdout=subprocess.PIPE, text=True)
                viewer.stdout.readline()  # started
                time.sleep(2.0)  # connected and drawing
            send, close, _ = udp_sender(f"127.0.0.1:{port}", single_float=True)
            player = Player(TwinSettings(), send, batch)
            rec0 = client.request("snapshot")["snapshot"]["recording"]["cpu_s"]
            cpu0 = _cpu_s(f"/proc/{proc.pid}/stat")
            ui0 = _cpu_s(f"/proc/{viewer.pid}/stat") if tui else 0.0
            player.play(duration_s)
            ui_cpu = _cpu_s(f"/proc/{viewer.pid}/stat") - ui0 if tui else 0.0
            close()
            snap = _settle(client, player.sent * batch)
            cpu = _cpu_s(f"/proc/{proc.pid}/stat") - cpu0
            client.close()
        finally:
            got = {}
            if viewer is not None:
                viewer.send_signal(signal.SIGTERM)
                got = json.loads(viewer.communicate(timeout=30)[0] or "{}")
            proc.send_signal(signal.SIGTERM)
            proc.wait(30)
        r = _report("udp" + ("+foxglove" if foxglove else "") + ("+tui" if tui else ""),
                    observer, duration_s, player.sent * batch, snap, cpu, rec_dir, rec0)
        if tui:
            r["tui_cpu_percent_of_one_core"] = 100.0 * ui_cpu / duration_s
            r["tui_redraw_hz"] = got.get("redraws", 0) / max(got.get("seconds", 1.0), 1e-9)
        elif viewer is not None:
            r["foxglove_messages"], r["foxglove_bytes"] = got.get("messages", 0), \
                got.get("bytes", 0)
        return r



def bench_live_can(duration_s: float = 60.0, observer: str = "ukf", particles: int = 1024,
                   bus: str = "virtual") -> dict:
    """CAN on python-can's virtual bus, or ``bus="slcan"``: an slcan adapter emulated on a
    pseudo-terminal (the twin writes the adapter's ASCII frames; python-can's slcan interface
    reads them from the terminal, as from a USB-serial adapter)."""
    from appliance.config import load_config
    from appliance.live.runtime import Appliance
    from drivers.canbus.source import can_sender

    pty_fds = None
    if bus == "slcan":
        master, slave = os.openpty()
        tty.setraw(slave)
        pty_fds = (master, slave)
        where = f"slcan:{os.ttyname(slave)}"
    else:
        where = "virtual:boomstate-bench"
    with tempfile.TemporaryDirectory(prefix="boomstate-bench-") as tmp:
        sock, rec_dir = f"{tmp}/control.sock", Path(tmp) / "rec"
        over = {"input.can": where, "control.socket": sock,
                "record.dir": str(rec_dir), "observer.kind": observer,
                "observer.sensors": "gyro1,s2"}
        if observer == "pf":
            over["observer.particles"] = particles
        app = Appliance(load_config(None, over))
        if pty_fds is None:
            send, close, _ = can_sender(where, 1000.0)
        else:
            send, close = slcan_adapter(pty_fds)
        player = Player(TwinSettings(), send, 1)
        sender_cpu = []

        def play():
            t0 = time.thread_time()
            player.play(duration_s)
            sender_cpu.append(time.thread_time() - t0)

        app.start()
        try:
            client = ControlClient.when_up(sock)
            t = threading.Thread(target=play, name="twin")
            rec0 = client.request("snapshot")["snapshot"]["recording"]["cpu_s"]
            cpu0 = _cpu_s("/proc/self/stat")
            t.start()
            t.join()
            cpu = _cpu_s("/proc/self/stat") - cpu0 - sender_cpu[0]
            snap = _settle(client, player.sent)
            client.close()
        finally:
            app.stop()
            close()
        return _report(f"can/{bus}", observer, duration_s, player.sent, snap, cpu, rec_dir, rec0)


def slcan_adapter(fds: tuple[int, int]):
    """(send, close) writing one cycle's frames as an slcan adapter would ("tIIILDD..\\r")."""
    from drivers.canbus.layout import load_layout

    layout = load_layout()
    ids = sorted(layout.frames)
    master = fds[0]
    os.set_blocking(master, False)

    def send(seq: int, t_ns: np.ndarray, values: np.ndarray) -> None:
        out = []
        for k in range(len(t_ns)):
            for fid in ids:
                data = layout.encode(fid, (seq + k) & 0xFF, values[k])
                out.append(f"t{fid:03X}{len(data)}{data.hex().upper()}\r")
        try:
            os.write(master, "".join(out).encode())
        except BlockingIOError:
            pass  # the terminal's buffer is full: frames lost, as on an overrun adapter
        try:
            os.read(master, 4096)  # whatever the interface wrote to its adapter
        except BlockingIOError:
            pass

    def close() -> None:
        for fd in fds:
            os.close(fd)

    return send, close


def format_live(r: dict) -> str:
    return (f"  {r['path']:10s} {r['observer']:3s}: {r['estimated']} of {r['arrived']} arrived "
            f"samples estimated ({r['lost_in_appliance']} lost inside), latency p50 "
            f"{r['latency_p50_us']:.0f} us, p99 {r['latency_p99_us']:.0f} us, max "
            f"{r['latency_max_us']:.0f} us, {r['deadline_misses']} over 1 ms; compute p50 "
            f"{r['compute_p50_us']:.1f} us; CPU {r['cpu_percent_of_one_core']:.1f}% of a core; "
            f"recording {r['recording_mb_per_min']:.2f} MB/min, recorder "
            f"{r['recorder_cpu_percent_of_one_core']:.1f}% of a core"
            + (f"; Foxglove client got {r['foxglove_messages']:,} messages "
               f"({r['foxglove_bytes'] / 1e6:.1f} MB)" if "foxglove_messages" in r else "")
            + (f"; the screen (120x40) redrew at {r['tui_redraw_hz']:.1f} Hz using "
               f"{r['tui_cpu_percent_of_one_core']:.1f}% of a core"
               if "tui_redraw_hz" in r else ""))
