"""The fleet on a real cluster: `dask scheduler` and two `dask worker` processes on
localhost, `fleet estimate --scheduler`; one worker is killed mid-run and every recording is
still done, exactly once, with the estimate serial `estimate` gives."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from appliance.fleet.estimate import fleet_estimate
from appliance.offline import run_estimate
from appliance.recording.json_mcap import write_recording
from appliance.recording.simulation import simulated_recording
from drivers.twin.source import TwinSettings

DASK = str(Path(sys.executable).with_name("dask"))


def _start(args: list[str], log: Path) -> subprocess.Popen:
    with log.open("w") as fh:  # the child keeps its own descriptor
        return subprocess.Popen([DASK, *args], stdout=fh, stderr=subprocess.STDOUT,
                                start_new_session=True)  # its own group: killed with its nanny


def _stop(p: subprocess.Popen, sig=signal.SIGTERM) -> None:
    if p.poll() is None:
        os.killpg(p.pid, sig)
        p.wait(30)


@pytest.fixture
def cluster(tmp_path):
    sched_file = tmp_path / "scheduler.json"
    procs = [_start(["scheduler", "--scheduler-file", str(sched_file), "--port", "0",
                     "--no-dashboard"], tmp_path / "scheduler.log")]
    t0 = time.monotonic()
    while not sched_file.exists() and time.monotonic() - t0 < 60:
        time.sleep(0.2)
    address = json.loads(sched_file.read_text())["address"]
    for i in range(2):
        procs.append(_start(["worker", "--scheduler-file", str(sched_file), "--nthreads", "1",
                             "--no-dashboard", "--name", f"w{i}"], tmp_path / f"worker{i}.log"))
    yield address, procs
    for p in reversed(procs):
        _stop(p)


def test_a_killed_worker_loses_no_recording(cluster, tmp_path, params):
    address, procs = cluster
    paths = []
    for seed in range(31, 39):
        f = tmp_path / f"crane-{seed}.mcap"
        write_recording(f, simulated_recording(TwinSettings(duration_s=3.0, seed=seed),
                                               params))
        paths.append(f)
    out = tmp_path / "out"
    done = []

    def kill_after_two(n, total):
        done.append(n)
        if n == 2:
            _stop(procs[1], signal.SIGKILL)  # worker w0 and its nanny, mid-run

    r = fleet_estimate(paths, out, scheduler=address, progress=kill_after_two)
    assert procs[1].poll() is not None and done[-1] == len(paths)
    assert "Remove worker" in (tmp_path / "scheduler.log").read_text()  # the scheduler saw it
    assert r["failed"] == 0 and r["done"] == len(paths)
    rows = r["rows"]
    assert sorted(x["recording"] for x in rows) == sorted(str(p) for p in paths)
    assert len({x["estimate"] for x in rows}) == len(paths)  # one output each
    assert sorted(p.name for p in out.glob("*.json")) == sorted(
        Path(x["estimate"]).with_suffix(".json").name for x in rows)
    assert not [p for p in out.iterdir() if p.name.startswith(".")]
    serial = tmp_path / "serial.csv"
    for p, x in zip(paths, rows, strict=True):
        run_estimate(p, "gyro1,s2", serial)
        assert (out / x["estimate"]).read_bytes() == serial.read_bytes()
