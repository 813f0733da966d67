"""Progress bars: drawn on a terminal only, and never a change to the work they follow."""

import io

import numpy as np
import pytest

import observers.estimate as E
from appliance.core.channels import parse_sensor_set
from appliance.core.progress import Progress
from appliance.recording.simulation import simulated_recording
from appliance.replay.session import replay
from drivers.twin.source import TwinSettings
from observers.factory import make_observer


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_the_bar_shows_done_total_elapsed_and_time_left():
    bar = Progress("estimate", 200, "steps", stream=Terminal())
    assert bar.line(50, bar.t0 + 10.0) == (
        "estimate [#######                       ] 50/200 steps, 10 s, 30 s left")
    assert bar.line(200, bar.t0 + 40.0).startswith("estimate [" + "#" * 30 + "] 200/200")


def test_nothing_is_drawn_where_stderr_is_not_a_terminal():
    out = io.StringIO()
    with Progress("estimate", 10, stream=out, delay_s=0.0) as bar:
        assert not bar.enabled
        bar.update(5)
    assert out.getvalue() == ""


def test_on_a_terminal_the_bar_redraws_one_line_and_ends_it():
    out = Terminal()
    with Progress("replay", 0, "frames", stream=out, delay_s=0.0) as bar:
        bar.update(3, total=6)  # the total learnt late
        bar.update(6)
    text = out.getvalue()
    assert text.startswith("\r") and text.endswith("\n") and text.count("\n") == 1
    assert "6/6 frames" in text.splitlines()[-1]


def test_quick_work_draws_no_bar():
    out = Terminal()
    with Progress("estimate", 10, stream=out) as bar:  # the default delay
        bar.update(10)
    assert out.getvalue() == ""


@pytest.mark.parametrize("kind", ["ukf", "pf"])
def test_an_estimate_in_chunks_for_its_bar_is_the_same_bit_for_bit(kind, params, monkeypatch):
    rec = simulated_recording(TwinSettings(duration_s=2.0, seed=9), params)
    mask = parse_sensor_set("gyro1,s2")

    def run(progress):
        obs = make_observer(kind, particles=128 if kind == "pf" else None,
                            backend="serial" if kind == "pf" else None)
        return E.estimate(obs, rec.sensors, mask, progress)

    whole = run(None)
    monkeypatch.setattr(E, "PROGRESS_CHUNK", 700)
    seen = []
    chunked = run(seen.append)
    assert seen == [700, 1400, 2001] == [700, 1400, rec.sensors.shape[0]]
    for name in ("x", "P", "nis", "flags", "augmented", "ess"):
        a, b = getattr(whole, name), getattr(chunked, name)
        assert (a is None and b is None) or np.array_equal(a, b, equal_nan=True), name


def test_replay_reports_its_progress_up_to_the_last_frame(tmp_path, params):
    from appliance.recording.json_mcap import write_recording

    f = tmp_path / "r.mcap"
    write_recording(f, simulated_recording(TwinSettings(duration_s=1.5, seed=3), params))
    calls = []
    r = replay(f, progress=lambda done, total: calls.append((done, total)))
    assert calls and calls[-1] == (r["frames"], r["frames"])
    assert [d for d, _ in calls] == sorted(d for d, _ in calls)
