"""The terminal UI against a real appliance process fed by the twin (Textual's Pilot)."""

import asyncio
import subprocess
import sys
import time

import pytest

from appliance.framing import ControlClient
from tests.appliance.live import RunningAppliance
from tui.app import BoomstateTui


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
            raise TimeoutError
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
        await wait_until(pilot, lambda: tui.snap is not None and tui.snap["started"])
        seq0, x0 = tui.snap["seq"], tui.snap["state"]["theta2"]
        await wait_until(pilot, lambda: tui.snap["seq"] > seq0 + 200)
        assert tui.snap["state"]["theta2"] != x0  # live values that change
        assert tui.connected and "live" in str(tui.query_one("#top").render())

        t_key = time.monotonic()
        await pilot.press("1")  # s1 on
        await wait_until(pilot, lambda: tui.snap["sensors"]["s1"])
        assert time.monotonic() - t_key < 1.0
        assert mask(fed_appliance)["sensors"] == {"s1": True, "s2": True, "gyro1": True,
                                                  "gyro2": False}
        await pilot.pause(0.2)
        assert "[1]s1 ■" in str(tui.query_one("#controls").render())

        await pilot.press("minus", "p")  # the particle filter with 256 particles
        await wait_until(pilot, lambda: tui.snap["observer"]["observer"] == "pf")
        assert tui.snap["observer"]["particles"] == 256
        await pilot.press("u")
        await wait_until(pilot, lambda: tui.snap["observer"]["observer"] == "ukf")

        await pilot.press("r")  # recording off, then on again into a new file
        await wait_until(pilot, lambda: not tui.snap["recording"]["recording"])
        await pilot.press("r")
        await wait_until(pilot, lambda: tui.snap["recording"]["recording"])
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
            up = tui.snap["uptime_s"]
            await wait_until(pilot, lambda: tui.snap["uptime_s"] != up)  # the new one's
        finally:
            assert second.stop() == 0
        await pilot.press("q")
