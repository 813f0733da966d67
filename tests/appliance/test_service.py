"""The appliance under systemd: sd_notify readiness, watchdog, status and stopping, the unit
file, the shipped configuration and journal-style logs."""

import logging
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path

import pytest

from appliance.cli.main import main
from appliance.config import OPTIONS, load_config
from appliance.core.framing import ControlClient
from appliance.live.logs import JournalFormatter, RateLimitedCounterLog, under_journal
from appliance.live.runtime import Appliance
from appliance.live.sdnotify import Notifier
from appliance.recording.files import open_recording
from tests.appliance.live import (
    RunningAppliance,
    appliance_here,
    free_udp_port,
    send_paced,
    twin_samples,
)

ROOT = Path(__file__).resolve().parents[2]


class FakeSystemd:
    """The notification socket systemd would own: collects (time, message) datagrams."""

    def __init__(self, path: Path):
        self.path = str(path)
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(self.path)
        self.sock.settimeout(0.05)
        self.messages: list[tuple[float, str]] = []

    def collect(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                self.messages.append((time.monotonic(), self.sock.recv(4096).decode()))
            except TimeoutError:
                pass

    def wait_for(self, text: str, timeout: float = 240.0) -> float:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for t, m in self.messages:
                if text in m.split("\n"):
                    return t
            self.collect(0.05)
        raise TimeoutError(f"no {text} in {self.messages}")

    def times(self, text: str, since: float = 0.0, until: float = 1e18) -> list[float]:
        return [t for t, m in self.messages if text in m.split("\n") and since <= t <= until]


@pytest.fixture
def systemd(tmp_path):
    sd = FakeSystemd(tmp_path / "notify")
    yield sd
    sd.sock.close()


def test_notifier_speaks_to_a_path_and_an_abstract_socket(tmp_path, systemd):
    sd = systemd
    n = Notifier({"NOTIFY_SOCKET": sd.path, "WATCHDOG_USEC": "2000000"})
    assert n.enabled and n.watchdog_s == 2.0
    assert n.notify("READY=1", "STATUS=hello")
    sd.collect(0.1)
    assert sd.messages[0][1] == "READY=1\nSTATUS=hello"
    abstract = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    abstract.bind(f"\0boomstate-test-{os.getpid()}")
    n2 = Notifier({"NOTIFY_SOCKET": f"@boomstate-test-{os.getpid()}"})
    assert n2.notify("WATCHDOG=1") and abstract.recv(100) == b"WATCHDOG=1"
    assert Notifier({}).notify("READY=1") is False  # outside systemd: nothing, no error
    assert Notifier({"WATCHDOG_USEC": "5", "WATCHDOG_PID": "1"}).watchdog_s == 0.0
    gone = Notifier({"NOTIFY_SOCKET": str(tmp_path / "nobody")})
    assert gone.notify("READY=1") is False and gone.errors == 1
    for x in (n, n2, gone):
        x.close()
    abstract.close()


def test_the_service_signals_ready_pings_while_fed_and_stops_cleanly(tmp_path, systemd):
    sd = systemd
    port = free_udp_port()
    sock = tmp_path / "control.sock"
    env = {**os.environ, "NOTIFY_SOCKET": sd.path, "WATCHDOG_USEC": "400000"}
    t_exec = time.monotonic()
    proc = subprocess.Popen(
        [sys.executable, "-m", "appliance.cli", "run", "--udp", f"127.0.0.1:{port}",
         "--socket", str(sock), "--record", str(tmp_path / "rec"),
         "--watchdog-require-input-s", "1"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        t_ready = sd.wait_for("READY=1")
        assert sock.exists()  # the control socket is up before READY=1
        # a sample sent the moment READY=1 came is estimated
        s, vals = twin_samples(2000)
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

        class App:  # what send_paced needs
            def send(self, data):
                tx.sendto(data, ("127.0.0.1", port))

        t_feed = time.monotonic()
        feeder = threading.Thread(target=send_paced, args=(App(), s, vals, 0, 2000))
        feeder.start()
        sd.collect(2.0)
        t_fed = time.monotonic()
        feeder.join()
        t_last = time.monotonic()  # the last sample is out (later than t_fed on a busy box)
        tx.close()
        sd.collect(2.5)  # no input from here on: after 1 s the pings stop
        c = ControlClient(str(sock))
        snap = c.request("snapshot")["snapshot"]
        c.close()
        assert snap["loop"]["processed"] == 2000
        assert not snap["health"]["healthy"] and "no input" in snap["health"]["reason"]
        pings = sd.times("WATCHDOG=1", t_feed + 0.3, t_fed)
        assert 6 <= len(pings) <= 12  # every 0.2 s (half of WatchdogSec) while fed
        assert not sd.times("WATCHDOG=1", t_last + 1.5)  # starved: no pings
        assert any(m.startswith("STATUS=") and "Hz in" in m for _, m in sd.messages)
        proc.send_signal(signal.SIGTERM)
        sd.wait_for("STOPPING=1", timeout=10)
        assert proc.wait(20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
        err = proc.stderr.read().decode()
        proc.stderr.close()
    rec = open_recording(next((tmp_path / "rec").glob("*.mcap"))).as_received()
    assert not rec.truncated and len(rec.estimates["seq"]) == 2000, err
    assert t_ready > t_exec


def test_a_stalled_loop_stops_the_watchdog_while_the_rest_still_runs(tmp_path, systemd):
    sd = systemd
    port = free_udp_port()
    cfg = load_config(None, {"input.udp": f"127.0.0.1:{port}",
                             "control.socket": str(tmp_path / "c.sock")})
    notifier = Notifier({"NOTIFY_SOCKET": sd.path, "WATCHDOG_USEC": "200000"})
    app = Appliance(cfg, notifier)
    stall, stalled = threading.Event(), threading.Event()
    step = app.loop.observer.step

    def slow_step(*args):
        if stall.is_set():
            stalled.set()
            while stall.is_set():  # stuck, as a deadlocked or runaway step would be
                time.sleep(0.01)
        return step(*args)

    app.loop.observer.step = slow_step
    s, vals = twin_samples(3000)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    class Feed:
        def send(self, data):
            tx.sendto(data, ("127.0.0.1", port))

    app.start()
    try:
        feeder = threading.Thread(target=send_paced, args=(Feed(), s, vals, 0, 3000))
        feeder.start()
        sd.collect(1.0)
        stall.set()
        assert stalled.wait(2.0)
        t0 = time.monotonic()
        sd.collect(1.0)
        c = ControlClient(str(tmp_path / "c.sock"))  # the control socket still answers
        assert c.request("status")["ok"]
        c.close()
        t1 = time.monotonic()
        stall.clear()
        feeder.join()
        sd.collect(0.5)
    finally:
        app.stop()
        notifier.close()
        tx.close()
    assert len(sd.times("WATCHDOG=1", 0, t0 - 0.3)) >= 3
    assert not sd.times("WATCHDOG=1", t0 + 0.05, t1)
    assert sd.times("WATCHDOG=1", t1 + 0.05)  # back once the loop moves again
    assert app.loop.stats["processed"] == 3000  # the backlog was worked off


def test_the_unit_file_verifies():
    exe = shutil.which("boomstate") or str(Path(sys.executable).parent / "boomstate")
    text = (ROOT / "systemd" / "boomstate.service").read_text()
    assert "/opt/boomstate/venv/bin/boomstate" in text
    for key in ("Type=notify", "WatchdogSec=", "Restart=always", "User=boomstate",
                "ProtectSystem=strict", "ProtectHome=yes", "NoNewPrivileges=yes",
                "PrivateTmp=yes", "StateDirectory=boomstate", "RuntimeDirectory=boomstate"):
        assert key in text
    tmp = Path(os.environ.get("TMPDIR", "/tmp")) / f"boomstate-verify-{os.getpid()}"
    tmp.mkdir(exist_ok=True)
    unit = tmp / "boomstate.service"  # verify needs the ExecStart binary to exist
    unit.write_text(text.replace("/opt/boomstate/venv/bin/boomstate", exe))
    r = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True,
                       text=True)
    assert r.returncode == 0 and not r.stderr.strip(), r.stderr


def unit_directives(name: str) -> list[str]:
    text = (ROOT / "systemd" / "boomstate.service").read_text()
    return [ln.split("=", 1)[1] for ln in text.splitlines() if ln.startswith(name + "=")]


@pytest.mark.skipif(shutil.which("systemd-analyze") is None,
                    reason="this machine has no systemd-analyze (the systemd package)")
def test_the_unit_is_locked_down_and_restarts_for_ever():
    r = subprocess.run(["systemd-analyze", "security", "--offline=yes", "--no-pager",
                        str(ROOT / "systemd" / "boomstate.service")], capture_output=True,
                       text=True)
    line = next(x for x in r.stdout.splitlines() if "Overall exposure level" in x)
    exposure = float(line.split(":")[1].split()[0])
    assert exposure <= 2.0, r.stdout
    assert unit_directives("StartLimitIntervalSec") == ["0"]  # never ends in "failed"
    assert unit_directives("Restart") == ["always"]
    for name in ("MemoryMax", "TasksMax", "LimitNOFILE", "LimitCORE", "UMask",
                 "IPAddressDeny", "DevicePolicy", "ProtectProc"):
        assert unit_directives(name), name


def allowed_system_calls() -> set[str]:
    """What the unit's SystemCallFilter= lines let through, as systemd expands its groups."""
    out = subprocess.run(["systemd-analyze", "syscall-filter", "--no-pager"],
                         capture_output=True, text=True, check=True).stdout
    groups: dict[str, list[str]] = {}
    cur = None
    for ln in out.splitlines():
        if ln.startswith("@"):
            cur = ln.split()[0]
            groups[cur] = []
        elif cur and ln.strip() and not ln.strip().startswith("#"):
            groups[cur].append(ln.strip())

    def expand(names) -> set[str]:
        got = set()
        for n in names:
            got |= expand(groups.get(n, [])) if n.startswith("@") else {n}
        return got

    allowed: set[str] = set()
    for line in unit_directives("SystemCallFilter"):
        if line.startswith("~"):
            allowed -= expand(line[1:].split())
        else:
            allowed |= expand(line.split())
    return allowed


def can_trace() -> bool:
    """strace is there and may trace here (a container may refuse ptrace)."""
    if shutil.which("strace") is None:
        return False
    return subprocess.run(["strace", "-f", "-qq", "-c", "-o", os.devnull, "true"],
                          capture_output=True).returncode == 0


@pytest.mark.skipif(shutil.which("systemd-analyze") is None or not can_trace(),
                    reason="this machine has no systemd-analyze, or no strace, or forbids "
                           "ptrace (a container without CAP_SYS_PTRACE)")
def test_the_units_system_call_filter_lets_through_every_call_the_appliance_makes(tmp_path):
    """The appliance under strace, as the unit runs it (start, samples, the particle filter on
    all cores, a new recording file, a snapshot, stop): every system call it made is one the
    unit's filter allows, so the filter cannot kill the service in the field."""
    trace = tmp_path / "calls.txt"
    app = RunningAppliance(tmp_path, "--observer", "pf", "--particles", "1024",
                           prefix=("strace", "-f", "-qq", "-c", "-o", str(trace)))
    s, vals = twin_samples(1500)
    send_paced(app, s, vals, 0, 1500, batch=5)
    app.wait_processed(1400)
    assert app.client.request("record", action="rotate")["ok"]
    app.snapshot()
    child = subprocess.run(["pgrep", "-P", str(app.proc.pid)], capture_output=True, text=True)
    pid = int(child.stdout.split()[0])  # the appliance under strace
    app.client.close()
    os.kill(pid, signal.SIGTERM)
    assert app.proc.wait(30) == 0
    app.tx.close()
    app.log.close()
    lines = trace.read_text().splitlines()
    calls = {ln.split()[-1] for ln in lines[2:] if ln.strip() and not ln.startswith("-")
             and ln.split()[-1] != "total"}
    assert len(calls) > 30, lines  # strace counted them
    assert calls <= allowed_system_calls(), calls - allowed_system_calls()


def test_the_shipped_config_is_valid_and_names_every_option(capsys):
    path = ROOT / "systemd" / "boomstate.toml"
    assert main(["check-config", str(path)]) == 0
    assert "valid" in capsys.readouterr().out
    doc = tomllib.loads(path.read_text())
    assert {(s, k) for s, t in doc.items() for k in t} == {(o[0], o[1]) for o in OPTIONS}
    cfg = load_config(path)
    assert cfg.control.socket == "/run/boomstate/control.sock"
    for section, key, _t, default, *_ in OPTIONS:  # documented defaults, bar the paths
        if (section, key) not in {("control", "socket"), ("record", "dir")}:
            want = tuple(default) if isinstance(default, list) else default
            assert getattr(getattr(cfg, section), key) == want, (section, key)


@pytest.mark.parametrize("text, named", [
    ("[watchdog]\nrequire_input_s = -1\n", "[watchdog] require_input_s"),
    ("[output]\nudp = 'x'\n", "[output] udp"),
    ("[record]\nrotate_mb = '5'\n", "[record] rotate_mb"),
    ("[control]\nsockett = ''\n", "[control] sockett: unknown key"),
])
def test_check_config_exits_2_naming_the_key(tmp_path, capsys, text, named):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    assert main(["check-config", str(f)]) == 2
    assert named in capsys.readouterr().err


def test_journal_lines_carry_syslog_priorities_and_bad_frames_are_rate_limited(tmp_path,
                                                                              monkeypatch):
    f = (tmp_path / "stream").open("w")
    st = os.fstat(f.fileno())
    monkeypatch.setenv("JOURNAL_STREAM", f"{st.st_dev}:{st.st_ino}")
    assert under_journal(f) and not under_journal(sys.__stdout__)
    f.close()
    fmt = JournalFormatter("%(name)s: %(message)s")
    rec = logging.LogRecord("boomstate", logging.WARNING, "x", 1, "two\nlines", None, None)
    assert fmt.format(rec) == "<4>boomstate: two\n<4>lines"
    seen = []

    class Log:
        def warning(self, *a):
            seen.append(a[0] % a[1:])

    rl = RateLimitedCounterLog(Log(), "udp: malformed", every_s=10)
    for t, n in ((0.0, 1), (1.0, 50), (5.0, 500), (10.5, 900), (11.0, 950), (30.0, 950)):
        rl.update(n, t, "not msgpack")
    assert seen == ["udp: malformed: 1; last: not msgpack",
                    "udp: malformed: 899 more (900 in all); last: not msgpack",
                    "udp: malformed: 50 more (950 in all); last: not msgpack"]


def test_a_dead_thread_makes_the_appliance_unhealthy():
    """The recorder's, the control server's and a source's threads are supervised by the
    watchdog: once one has died the pings stop (systemd restarts the service), where a
    failing recording alone is retried in place."""
    from types import SimpleNamespace

    from appliance.live.service import Watchdog

    wd = Watchdog(Notifier({}), 1000.0, 0.0, 100.0)
    loop = SimpleNamespace(ring=[], heap=[], last_recv_ns=time.monotonic_ns())
    alive = {"recorder": True, "control": True}
    wd.threads = [(n, lambda n=n: alive[n]) for n in alive]
    wd(loop)
    assert wd.healthy
    alive["control"] = False
    wd.next_ns = 0
    wd(loop)
    assert not wd.healthy and wd.reason == "the control thread has stopped"


def test_a_running_appliance_supervises_its_threads(tmp_path):
    app, _ = appliance_here(tmp_path)
    try:
        assert [n for n, _ in app.watchdog.threads] == ["control", "recorder"]
        assert all(alive() for _, alive in app.watchdog.threads)
    finally:
        app.stop()


def test_set_observer_is_built_off_the_control_thread(tmp_path, monkeypatch):
    """A build that takes long (a cold kernel cache compiles for minutes) holds up neither the
    control socket nor the appliance: snapshots are served meanwhile, a second set_observer is
    refused, and the reply comes when the observer is in."""
    sock = str(tmp_path / "c.sock")
    app = Appliance(load_config(None, {"control.socket": sock, "input.udp": "127.0.0.1:0"}))
    real, gate = app.build_observer, threading.Event()

    def slow_build(*a, **kw):
        gate.wait(30)
        return real(*a, **kw)

    monkeypatch.setattr(app, "build_observer", slow_build)
    app.start()
    a, b = ControlClient(sock), ControlClient(sock)
    try:
        got = {}
        t = threading.Thread(target=lambda: got.update(
            a.request("set_observer", observer="pf", particles=256)))
        t.start()
        time.sleep(0.3)
        t0 = time.monotonic()
        assert b.request("snapshot")["ok"] and time.monotonic() - t0 < 1.0
        second = b.request("set_observer", observer="ukf")
        assert not second["ok"] and "being built" in second["error"]
        assert not got
        gate.set()
        t.join(60)
        assert got["ok"] and got["observer"] == "pf" and got["particles"] == 256
    finally:
        a.close()
        b.close()
        app.stop()


def test_check_config_reads_the_crane_and_tuning_files_it_names(tmp_path, capsys):
    """Without --warm too: a bad parameter or tuning file fails the check, naming the file and
    the key; a tared crane's file is named with its tare."""
    shipped = (ROOT / "observers" / "model" / "patu655.toml").read_text()
    crane = tmp_path / "crane.toml"
    cfg = tmp_path / "boomstate.toml"
    cfg.write_text(f'[observer]\nparams = "{crane}"\n')
    table = '\n[calibration]\njib_mass_offset = {{ value = {}, unit = "kg", source = "x" }}\n'
    crane.write_text(shipped + table.format(-12.5))
    assert main(["check-config", str(cfg)]) == 0
    assert f"crane {crane} (tared: its jib -12.50 kg)" in capsys.readouterr().out
    crane.write_text(shipped + table.format(120))
    assert main(["check-config", str(cfg)]) == 2
    assert f"{crane}: 'calibration.jib_mass_offset' must lie" in capsys.readouterr().err
    tuning = tmp_path / "observers.toml"
    tuning.write_text("[ukf\n")
    crane.write_text(shipped)
    cfg.write_text(f'[observer]\nparams = "{crane}"\ntuning = "{tuning}"\n')
    assert main(["check-config", str(cfg)]) == 2
    assert f"{tuning}: not valid TOML" in capsys.readouterr().err
