"""The terminal UI against a real appliance process fed by the twin (Textual's Pilot)."""

import asyncio
import subprocess
import sys
import time
from pathlib import Path

import pytest

from appliance.core.framing import ControlClient
from tests.appliance.live import RunningAppliance
from tui.app import BoomstateTui

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def fed_appliance(tmp_path):
    """`boomstate run` fed by `boomstate sim` (the twin in real time), each its own process."""
    app = RunningAppliance(tmp_path, "--sensors", "gyro1,s2")
    twin = subprocess.Popen([sys.executable, "-m", "appliance.cli", "sim", "--udp",
                             f"127.0.0.1:{app.port}", "--duration", "120", "--batch", "5"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    yield app
    twin.terminate()
    twin.wait(10)
    assert app.stop() == 0


async def wait_until(pilot, cond, timeout=15.0):
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > timeout:
            raise TimeoutError(getattr(pilot.app, "message", ""))
        await pilot.pause(0.05)


def mask(app) -> dict:
    c = ControlClient(app.sock_path)
    try:
        return c.request("snapshot")["snapshot"]
    finally:
        c.close()


def test_keys_steer_the_appliance_and_the_screen_follows(fed_appliance):
    asyncio.run(steer(fed_appliance))


async def steer(fed_appliance):
    tui = BoomstateTui(fed_appliance.sock_path)
    async with tui.run_test(size=(100, 30)) as pilot:
        await wait_until(pilot, lambda: tui.snap is not None and tui.snap.started)
        seq0, x0 = tui.snap.seq, tui.snap.state["theta2"]
        await wait_until(pilot, lambda: tui.snap.seq > seq0 + 200)
        assert tui.snap.state["theta2"] != x0  # live values that change
        assert tui.connected and "live" in str(tui.query_one("#top").render())

        await pilot.press("1")  # s1 on
        await wait_until(pilot, lambda: tui.snap.sensors["s1"])
        assert mask(fed_appliance)["sensors"] == {"s1": True, "s2": True, "gyro1": True,
                                                  "gyro2": False}
        await pilot.pause(0.2)
        assert "[1]s1 ■" in str(tui.query_one("#controls").render())

        await pilot.press("minus", "p")  # the particle filter with 256 particles
        await wait_until(pilot, lambda: tui.snap.observer["observer"] == "pf")
        assert tui.snap.observer["particles"] == 256
        await pilot.press("u")
        await wait_until(pilot, lambda: tui.snap.observer["observer"] == "ukf")

        await pilot.press("r")  # recording off, then on again into a new file
        await wait_until(pilot, lambda: not tui.snap.recording["recording"])
        await pilot.press("r")
        # the new file open and written to (the flag says recording before the file opens)
        await wait_until(pilot, lambda: tui.snap.recording["recording"]
                         and tui.snap.recording["bytes"] > 0)
        files = tui.snap.recording["files"]
        await pilot.press("n")  # go on in a new file
        await wait_until(pilot, lambda: tui.snap.recording["files"] >= files + 1)
        await pilot.press("z")  # the filter restarts from the next sample
        await wait_until(pilot, lambda: tui.message == "reset: ok")
        await pilot.press("plus")  # back to 1024 particles for the next [p], said on the header
        assert tui.particles == 1024 and "1024 particles on [p]" in tui.message
        await pilot.press("s", "w")  # the plot: the next state, the next window
        assert (tui.state, tui.window_s) == ("omega1", 120.0)
        await pilot.press("question_mark")
        await wait_until(pilot, lambda: type(tui.screen).__name__ == "HelpScreen")
        await pilot.press("escape")
        await wait_until(pilot, lambda: type(tui.screen).__name__ != "HelpScreen")
        await pilot.press("q")
    assert not tui.is_running


def test_the_screen_says_so_when_the_appliance_is_not_there(tmp_path):
    asyncio.run(offline(tmp_path))


async def offline(tmp_path):
    tui = BoomstateTui(str(tmp_path / "nobody.sock"))
    async with tui.run_test(size=(80, 24)) as pilot:
        await pilot.pause(0.5)
        assert not tui.connected and "waiting for the appliance" in tui.message
        await pilot.press("1")  # no snapshot yet: nothing to toggle, and no crash
        await pilot.press("q")


def test_the_screen_reconnects_when_the_appliance_restarts(tmp_path):
    asyncio.run(restart(tmp_path))


async def restart(tmp_path):
    first = RunningAppliance(tmp_path)
    tui = BoomstateTui(first.sock_path)
    async with tui.run_test(size=(80, 24)) as pilot:
        await wait_until(pilot, lambda: tui.connected and tui.snap is not None)
        assert first.stop() == 0
        await wait_until(pilot, lambda: not tui.connected)
        assert "lost the appliance" in tui.message or "waiting" in tui.message
        second = RunningAppliance(tmp_path)  # the same socket path, as after a restart
        try:
            await wait_until(pilot, lambda: tui.connected and tui.reconnects >= 1, 60)
            assert "again" in tui.message
            up = tui.snap.uptime_s
            await wait_until(pilot, lambda: tui.snap.uptime_s != up)  # the new one's
        finally:
            assert second.stop() == 0
        await pilot.press("q")


def test_replay_mode_pauses_steps_changes_speed_and_seeks(tmp_path):
    asyncio.run(replay_mode(tmp_path))


async def replay_mode(tmp_path):
    from appliance.config import load_config
    from appliance.live.loop_commands import ReplaySeek
    from appliance.live.runtime import Appliance
    from appliance.recording.files import open_recording
    from appliance.replay.session import ReplayOptions, recorded_frames
    from drivers.replay import ReplaySource, SampleFeeder

    rec = open_recording(ROOT / "recordings" / "cycle-40s.mcap").as_received()
    kind, frames = recorded_frames(rec, ReplayOptions(t_to=20.0))
    assert kind == "samples"
    holder = {}

    def source(ring):
        dec = SampleFeeder(ring)
        return ReplaySource(frames, lambda now, f: dec.handle(now, f[1], f[2], f[3]),
                            dec.counters, "cycle",
                            on_seek=lambda: holder["app"].loop.command(ReplaySeek()),
                            tracker_owner=dec)

    sock = str(tmp_path / "c.sock")
    app = Appliance(load_config(None, {"control.socket": sock, "input.udp": "127.0.0.1:0"}),
                    source_factory=source)
    holder["app"] = app
    app.start()
    try:
        tui = BoomstateTui(sock)
        async with tui.run_test(size=(100, 30)) as pilot:
            await wait_until(pilot, lambda: tui.snap is not None and tui.snap.started)
            # the header is redrawn on the UI's own tick, after the snapshot that says replay
            await wait_until(pilot, lambda: "▶ replay" in str(tui.query_one("#top").render()))
            await pilot.press("space")
            await wait_until(pilot, lambda: tui.snap.replay["paused"])
            await pilot.pause(0.3)
            seq = tui.snap.seq
            await pilot.pause(0.3)
            assert tui.snap.seq == seq  # paused: nothing moves
            await pilot.press("full_stop", "full_stop", "full_stop")
            await wait_until(pilot, lambda: tui.snap.seq == seq + 3)  # three frames on
            await pilot.press("right_square_bracket")
            await wait_until(pilot, lambda: tui.snap.replay["speed"] == 2.0)
            pos = tui.snap.replay["position_s"]
            await pilot.press("right")
            await wait_until(pilot, lambda: tui.snap.replay["position_s"] >= pos + 4.9)
            await pilot.press("space")  # play on from there: the filter restarted at the seek
            await wait_until(pilot, lambda: tui.snap.seq > seq + 5000)
            assert tui.snap.started and not tui.snap.replay["paused"]
            await pilot.press("q")
    finally:
        app.stop()
