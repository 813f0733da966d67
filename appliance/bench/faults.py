"""``boomstate bench --faults``: faults injected into a live appliance, one row each: did it
survive (still running and answering), the samples lost, the time to recover, memory growth.

Each row starts `boomstate run` in its own process (recording, a 5 ms reorder window) and
feeds it the twin at 1 kHz over loopback UDP from 127.0.0.1 while the fault is made: control
fuzz; forged sequence numbers; a flood from a sender the allow-list rejects; 1,100 control
connections; unsigned datagrams where a key is required; the recording directory deleted; a
full disk (a small tmpfs, where the machine lets this process mount one) freed again; the
CAN adapter (slcan on a pseudo-terminal) unplugged and plugged back. The hostile-recording
row feeds crafted files to `boomstate info` and `estimate`. A sample is lost when the twin
sent it and no recording holds it. The harness: appliance.bench.fault_harness.
"""

from __future__ import annotations

import os
import random
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from appliance.bench.fault_harness import LiveAppliance, stop_left_running, until, whole
from appliance.bench.fuzz import fuzz_one
from appliance.bench.soak import _fds
from appliance.bench.status_probe import StatusProbe
from appliance.core.channels import CHANNELS
from appliance.core.framing import ControlClient
from appliance.replay.player import Player
from drivers.twin.source import TwinSettings

FUZZ_FRAMES = 20_000
ANSWER_MS = 50.0
RECOVER_S = 10.0
ZEROS = [0.0] * len(CHANNELS)


def row_control_fuzz(tmp: Path) -> dict:
    """8 fuzzing clients, and the status asked for every 50 ms from a process of its own
    (appliance.bench.status_probe) the whole time."""
    app = LiveAppliance(tmp)
    probe = StatusProbe(app.sock)
    feed = app.feed(12.0)
    r, sent = random.Random(20261218), 0
    clients = [ControlClient(app.sock) for _ in range(8)]
    while sent < FUZZ_FRAMES:
        for k in range(len(clients)):
            fuzz_one(clients, k, r, sent, app.sock)
            sent += 1
    for c in clients:
        c.close()
    feed.join()
    probe.close()
    worst = probe.worst_s()
    out = app.finish()
    return {**out, "detail": f"{sent:,} frames, status asked {len(probe.latency_s):,} times, "
                             f"within {worst * 1e3:.1f} ms at worst",
            "ok": whole(out) and worst * 1e3 <= ANSWER_MS}


def row_forged_sequences(tmp: Path) -> dict:
    """From the sender's own address: now and then a datagram 50,000 ahead, or 100,000
    behind, at the real sample's time (what a forged or corrupt number looks like)."""
    from drivers.udp.wire import encode

    app = LiveAppliance(tmp)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    feed = app.feed(8.0)
    t0 = time.monotonic()
    forged = 0
    while feed.is_alive():
        off = 50_000 if forged % 2 else -100_000 - forged
        sock.sendto(encode(app.last_seq + off, app.last_t + 1_000_000, ZEROS, True),
                    ("127.0.0.1", app.port))
        forged += 1
        time.sleep(0.05)
    sock.close()
    snap = app.client.request("snapshot")["snapshot"]
    out = app.finish()
    jumps = snap["loop"].get("unconfirmed_jumps", 0)
    return {**out, "detail": f"{forged} forged over {time.monotonic() - t0:.0f} s, {jumps} "
                             "held and dropped", "ok": whole(out)}


def row_rejected_flood(tmp: Path) -> dict:
    """The allow-list takes 127.0.0.1 only; 127.0.0.2 floods the port as fast as it can."""
    from drivers.udp.wire import encode

    app = LiveAppliance(tmp, '[input]\nudp_allow = ["127.0.0.1"]\n')
    flood = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    flood.bind(("127.0.0.2", 0))
    data = encode(1, 0, ZEROS, True)
    feed = app.feed(8.0)
    n = 0
    while feed.is_alive():
        for _ in range(200):
            flood.sendto(data, ("127.0.0.1", app.port))
        n += 200
        time.sleep(0.001)
    flood.close()
    c = app.client.request("snapshot")["snapshot"]["counters"]
    out = app.finish()
    return {**out, "detail": f"{n:,} datagrams from a rejected sender, {c['rejected']:,} "
                             "rejected", "ok": whole(out)}


def row_control_connections(tmp: Path) -> dict:
    app = LiveAppliance(tmp)
    feed = app.feed(6.0)
    time.sleep(1.0)  # its recording file open, its first snapshot served
    fds0 = _fds(app.proc.pid)
    held = []
    for _ in range(1100):
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            s.connect(app.sock)
        except OSError:
            s.close()
            continue
        held.append(s)
    t = time.monotonic()  # a client connected before them (an operator's screen) is served
    during = time.monotonic() - t if app.client.request("status")["ok"] else None
    fresh = app.answers()  # one more is told the socket is full and closed
    for s in held:
        s.close()
    feed.join()
    back = until(lambda: _fds(app.proc.pid) <= fds0, RECOVER_S)
    out = app.finish()
    answered = f"in {during * 1e3:.1f} ms" if during is not None else "NOT answered"
    return {**out, "recover_s": back,
            "detail": f"{len(held):,} of 1,100 connected; an earlier client's status {answered} "
                      f"while they were open, a new one {'refused' if fresh is None else 'served'}"
                      "; recover: descriptors back where they were",
            "ok": whole(out) and during is not None
            and back is not None}


def row_unsigned(tmp: Path) -> dict:
    """A key is required: the twin signs, a forger does not (the same sequence numbers)."""
    from drivers.udp.wire import encode

    key = os.urandom(32)
    (tmp / "udp.key").write_bytes(key)
    app = LiveAppliance(tmp, f'[input]\nudp_key = "{tmp / "udp.key"}"\n')
    forger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    feed = app.feed(6.0, key=key)
    n = 0
    while feed.is_alive():
        forger.sendto(encode(app.last_seq + 1, app.last_t + 1_000_000, ZEROS, True),
                      ("127.0.0.1", app.port))
        n += 1
        time.sleep(0.002)
    forger.close()
    c = app.client.request("snapshot")["snapshot"]["counters"]
    out = app.finish()
    return {**out, "detail": f"{n:,} unsigned just ahead, {c['rejected']:,} rejected",
            "ok": whole(out) and c["rejected"] >= n}


def row_deleted_directory(tmp: Path) -> dict:
    app = LiveAppliance(tmp)
    feed = app.feed(8.0)
    time.sleep(3.0)
    shutil.rmtree(app.rec_dir)
    until(lambda: app.recording()["failed"] is not None, 3.0)
    back = until(lambda: app.recording()["failed"] is None and app.rec_dir.is_dir(), RECOVER_S)
    feed.join()
    out = app.finish()
    return {**out, "recover_s": back, "lost_expected": True,
            "detail": "the files so far deleted with it (their samples count as lost)",
            "ok": out["survived"] and back is not None}


def row_full_disk(tmp: Path) -> dict:
    mnt = tmp / "small"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=24m", "tmpfs", str(mnt)],
                      capture_output=True).returncode:
        return {"survived": None, "lost": None, "ok": False,
                "detail": "not run: this process may not mount a tmpfs"}
    try:
        app = LiveAppliance(tmp, rec_dir=mnt / "rec")
        feed = app.feed(12.0)
        time.sleep(2.0)
        filler = mnt / "filler"
        with filler.open("wb") as fh:
            try:
                while True:
                    fh.write(b"\0" * (1 << 20))
            except OSError:
                pass
        failed = until(lambda: app.recording()["failed"] is not None, 5.0)
        time.sleep(1.0)
        filler.unlink()
        back = until(lambda: app.recording()["failed"] is None, RECOVER_S)
        feed.join()
        out = app.finish()
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)
    return {**out, "recover_s": back, "lost_expected": True,
            "detail": f"full after {failed if failed is None else round(failed, 2)} s; "
                      "what came while full is lost, counted",
            "ok": out["survived"] and failed is not None and back is not None}


def row_can_unplugged(tmp: Path) -> dict:
    """An slcan adapter on a pseudo-terminal, reached by a fixed path (a link, as udev names
    a USB adapter): unplugged (the terminal closed, the link gone) for 3 s, then plugged back
    (a new terminal behind the same path)."""
    import tty

    from appliance.bench.live import slcan_adapter

    link = tmp / "ttyCAN"

    def plug():
        master, slave = os.openpty()
        tty.setraw(slave)
        link.unlink(missing_ok=True)
        link.symlink_to(os.ttyname(slave))
        return slcan_adapter((master, slave))

    adapter = {"now": plug()}
    app = LiveAppliance(tmp, can=f"slcan:{link}")
    sent = {"n": 0, "unplugged": False}
    lock = threading.Lock()  # the twin's writes and the unplugging take turns

    def send(seq, t_ns, values):
        with lock:
            if not sent["unplugged"]:
                adapter["now"][0](seq, t_ns, values)
                sent["n"] += 1

    feed = threading.Thread(target=lambda: Player(TwinSettings(), send, 1).play(12.0),
                            daemon=True)
    feed.start()
    time.sleep(3.0)
    with lock:
        sent["unplugged"] = True
        adapter["now"][1]()
        link.unlink()
    time.sleep(3.0)
    before = app.client.request("snapshot")["snapshot"]["loop"]["processed"]
    with lock:
        adapter["now"] = plug()
        sent["unplugged"] = False
    back = until(lambda: app.client.request("snapshot")["snapshot"]["loop"]["processed"]
                  > before + 100, RECOVER_S)
    with lock:  # once it is back, every cycle must be estimated again: the count starts with
        sent0 = sent["n"]  # the twin held until what it sent so far is estimated (read
        done0 = _settled(app)  # at once, cycles still on their way counted as found ones)
    feed.join()
    time.sleep(0.5)
    snap = app.client.request("snapshot")["snapshot"]
    after = sent["n"] - sent0
    lost_after = after - (snap["loop"]["processed"] - done0)
    out = app.finish()
    adapter["now"][1]()
    recorded = out.pop("recorded")
    return {**out, "lost": sent["n"] - recorded, "lost_expected": True, "recover_s": back,
            "lost_after_recovery": lost_after,
            "detail": f"{sent['n']:,} cycles sent while plugged, {recorded:,} recorded; once "
                      f"back, {lost_after:,} of {after:,} lost",
            "ok": out["survived"] and back is not None and lost_after <= 0.01 * max(after, 1)}


def _settled(app: LiveAppliance) -> int:
    """The appliance's processed count once two reads 50 ms apart agree (at most 2 s)."""
    last = -1
    for _ in range(40):
        n = app.client.request("snapshot")["snapshot"]["loop"]["processed"]
        if n == last:
            break
        last = n
        time.sleep(0.05)
    return last


def row_hostile_recordings(tmp: Path) -> dict:
    """`boomstate info` and `estimate` on each hostile copy of the reference recording: a
    clear error (exit 2) or what is whole of it (exit 0), never a traceback, in bounded
    memory (the children's peak resident size)."""
    import resource

    from appliance.bench.hostile import hostile_copies
    from appliance.recording.reference import reference_recording

    bad = []
    files = hostile_copies(reference_recording(), tmp)
    for f in files:
        for argv in (["info", str(f)], ["estimate", str(f), "--sensors", "gyro1,s2"]):
            p = subprocess.run([sys.executable, "-m", "appliance.cli", *argv],
                               capture_output=True, text=True, timeout=300)
            if p.returncode not in (0, 2) or "Traceback" in p.stderr:
                bad.append(f"{argv[0]} {f.name}: exit {p.returncode}")
    peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    return {"survived": not bad, "lost": 0, "rss_growth_mb": float("nan"),
            "detail": f"{len(files)} files, info and estimate each; children's peak RSS "
                      f"{peak_mb:.0f} MB" + (f"; {'; '.join(bad)}" if bad else ""),
            "ok": not bad and peak_mb < 1024}


ROWS = {
    "control fuzz": row_control_fuzz,
    "forged sequence numbers": row_forged_sequences,
    "flood from a rejected sender": row_rejected_flood,
    "1,100 control connections": row_control_connections,
    "unsigned datagrams, key required": row_unsigned,
    "recording directory deleted": row_deleted_directory,
    "full disk, freed again": row_full_disk,
    "CAN adapter unplugged and back": row_can_unplugged,
    "hostile recordings": row_hostile_recordings,
}


def bench_faults(rows: list[str] | None = None, say=None) -> dict:
    """Every row (or those named); ``ok``: every row passed."""
    say = say or (lambda line: None)
    out = {}
    for name, fn in ROWS.items():
        if rows and name not in rows:
            continue
        with tempfile.TemporaryDirectory(prefix="boomstate-faults-") as tmp:
            t = time.monotonic()
            try:
                r = fn(Path(tmp))
            except Exception as e:  # noqa: BLE001 (a row that cannot run is a failed row)
                r = {"survived": None, "lost": None, "ok": False,
                     "detail": f"the row did not run: {type(e).__name__}: {e}"}
            finally:
                stop_left_running()
            r["seconds"] = time.monotonic() - t
        out[name] = r
        say(format_row(name, r))
    return {"rows": out, "ok": all(r["ok"] for r in out.values())}


def format_row(name: str, r: dict) -> str:
    lost = "-" if r.get("lost") is None else f"{r['lost']:,}" + (
        " (expected)" if r.get("lost_expected") else "")
    if r.get("not_estimated"):
        lost += f", {r['not_estimated']:,} not estimated"
    rec = r.get("recover_s")
    rss = r.get("rss_growth_mb", float("nan"))
    p99 = r.get("latency_p99_us")
    return (f"  {'ok  ' if r['ok'] else 'FAIL'} {name:34s} survived "
            f"{'-' if r.get('survived') is None else 'yes' if r['survived'] else 'NO':3s}  lost "
            f"{lost:>16s}  recover {'-' if rec is None else f'{rec:.2f} s':>7s}  memory "
            f"{'-' if rss != rss else f'{rss:+.1f} MB':>8s}  p99 "
            f"{'-' if p99 is None else f'{p99:,.0f} us':>9s}  {r['detail']}")


def format_faults(r: dict) -> str:
    return "\n".join(["boomstate bench --faults: each fault against a live appliance fed at "
                      "1 kHz, recording"]
                     + [format_row(n, row) for n, row in r["rows"].items()])
