"""`boomstate demo` in tmux, as a person runs it: the screen comes up live, a key toggles a
sensor, `q` quits and leaves no process behind and a complete recording."""

import os
import subprocess
import sys
import time

from appliance.recording.files import open_recording


def tmux(*args, check=True) -> subprocess.CompletedProcess:
    return subprocess.run(["tmux", "-L", f"boomstate-test-{os.getpid()}", *args],
                          capture_output=True, text=True, check=check)


def screen() -> str:
    return tmux("capture-pane", "-p", "-t", "demo").stdout


def wait_screen(cond, timeout=240.0) -> str:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        s = screen()
        if cond(s):
            return s
        time.sleep(0.2)
    raise TimeoutError(f"the screen never showed it:\n{s}")


def seq_on(s: str) -> int:
    line = s.splitlines()[0]
    return int(line.split("seq")[1].split()[0]) if "seq" in line else -1


def test_demo_runs_live_takes_keys_and_quits_cleanly(tmp_path):
    cmd = f"{sys.executable} -m appliance.cli demo --dir {tmp_path}"
    tmux("new-session", "-d", "-s", "demo", "-x", "100", "-y", "30", cmd)
    try:
        first = wait_screen(lambda s: "● live" in s and "θ1 rad" in s and seq_on(s) > 0)
        later = wait_screen(lambda s: seq_on(s) > seq_on(first) + 500, timeout=20)
        assert "[1]s1 □" in later and "[2]s2 ■" in later  # the demo starts on gyro1,s2
        tmux("send-keys", "-t", "demo", "1")
        # theta1 is measured now (the table follows the toggles within a fifth of a second)
        wait_screen(lambda s: "[1]s1 ■" in s and "θ1 rad*" not in s, timeout=5)
        tmux("send-keys", "-t", "demo", "q")
        t0 = time.monotonic()
        while tmux("has-session", "-t", "demo", check=False).returncode == 0:
            assert time.monotonic() - t0 < 30, screen()
            time.sleep(0.2)
    finally:
        tmux("kill-server", check=False)
    left = subprocess.run(["pgrep", "-f", str(tmp_path)], capture_output=True, text=True)
    subprocess.run(["pkill", "-f", str(tmp_path)], check=False)  # none left for later tests
    assert left.stdout.strip() == ""  # the appliance and the twin are gone
    files = list((tmp_path / "recordings").glob("*.mcap"))
    assert len(files) == 1
    rec = open_recording(files[0]).as_received()
    assert not rec.truncated and len(rec.estimates["seq"]) > 500
    assert any(e["event"] == "sensors" for e in rec.events)


def test_a_dropped_terminal_stops_the_demo_and_leaves_nothing_running(tmp_path):
    """The operator's ssh connection drops (tmux goes, the demo gets SIGHUP): the appliance
    and the twin, in sessions of their own, stop too, and the recording is whole. The drop
    comes as soon as the screen shows the appliance live, while the UI is still starting:
    there one hang-up in three used to leave the UI stuck in its shutdown for good."""
    cmd = f"{sys.executable} -m appliance.cli demo --dir {tmp_path}"
    tmux("new-session", "-d", "-s", "demo", "-x", "100", "-y", "30", cmd)
    try:
        wait_screen(lambda s: "● live" in s)
    finally:
        tmux("kill-server", check=False)  # the terminal goes: SIGHUP to the demo
    t0 = time.monotonic()
    try:
        while subprocess.run(["pgrep", "-f", str(tmp_path)], capture_output=True).returncode == 0:
            assert time.monotonic() - t0 < 30, "the appliance or the twin still runs"
            time.sleep(0.2)
    finally:  # whatever the outcome, nothing of it may load the tests after
        subprocess.run(["pkill", "-f", str(tmp_path)], check=False)
    files = list((tmp_path / "recordings").glob("*.mcap"))
    assert len(files) == 1 and not open_recording(files[0]).as_received().truncated
