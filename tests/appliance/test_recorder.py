"""The recorder on its own: files rotate by time and size and on command, each complete."""

import time

import numpy as np
import pytest

from appliance.core.errors import RecordingError
from appliance.recording.block_mcap import as_recording, read_live_recording
from appliance.recording.blocks import SAMPLE_COLUMNS, Block
from appliance.recording.json_mcap import read_recording, write_recording
from appliance.recording.recorder import Recorder
from appliance.recording.simulation import simulated_recording
from drivers.twin.source import TwinSettings
from observers.model.params import load_params
from tests.files import claim_huge_chunks


def sample_block(k0, n=100):
    b = Block(SAMPLE_COLUMNS, n)
    c = b.cols
    c["recv_ns"][:] = 10**12 + np.arange(k0, k0 + n) * 10**6
    c["t_ns"][:] = np.arange(k0, k0 + n) * 10**6
    c["seq"][:] = np.arange(k0, k0 + n)
    c["values"][:] = np.random.default_rng(k0).normal(size=(n, 8))
    b.n = n
    return b.take()


def wait_for(cond, timeout=5.0):
    t0 = time.monotonic()
    while not cond() and time.monotonic() - t0 < timeout:
        time.sleep(0.02)
    assert cond()


def test_files_rotate_by_time_and_on_command_and_each_one_is_complete(tmp_path):
    r = Recorder(tmp_path, {"config": {"a": "1"}}, rotate_s=0.4, flush_s=0.1, fsync=False)
    r.start()
    k = 0
    for _ in range(10):
        r.put("samples", sample_block(k))
        r.raw_udp(10**12 + k, b"datagram %d" % k)
        k += 100
        time.sleep(0.1)
    r.command("rotate")
    r.put("samples", sample_block(k))
    time.sleep(0.3)
    r.command("stop")
    r.put("samples", sample_block(k + 100))  # not recording: dropped
    wait_for(lambda: r.state()["recording"] is False)
    r.stop()
    files = sorted(tmp_path.glob("*.mcap"))
    assert len(files) >= 3
    seqs = []
    for f in files:
        rec = read_live_recording(f)
        assert not rec.truncated and rec.metadata["config"] == {"a": "1"}
        seqs += rec.samples["seq"].tolist()
    assert seqs == list(range(k + 100))  # nothing lost at a rotation, nothing after stop


def test_a_file_past_its_size_limit_rotates(tmp_path):
    r = Recorder(tmp_path, rotate_bytes=20_000, flush_s=0.1, fsync=False)
    r.start()
    for k in range(0, 3000, 100):
        r.put("samples", sample_block(k))
        time.sleep(0.02)
    time.sleep(0.3)
    r.stop()
    files = sorted(tmp_path.glob("*.mcap"))
    assert len(files) >= 2
    assert sum(len(read_live_recording(f).samples["seq"]) for f in files) == 3000


def test_an_appliance_recording_reads_as_an_ordinary_one(tmp_path):
    r = Recorder(tmp_path, flush_s=0.1, fsync=False)
    r.start()
    r.put("samples", sample_block(100))
    r.put("samples", sample_block(0))  # out of order blocks: rows come back sorted
    time.sleep(0.2)
    r.stop()
    rec = as_recording(read_live_recording(next(tmp_path.glob("*.mcap"))))
    assert rec.sensors["seq"].tolist() == list(range(200))
    assert rec.topics["/samples"] == 200


def test_a_chunk_that_claims_a_terabyte_is_refused_not_allocated(tmp_path):
    """Both readers check a chunk's declared size before decompressing it: a small file that
    claims 1 TiB per chunk is an error naming the file, not a MemoryError or an OOM kill."""
    r = Recorder(tmp_path, flush_s=0.1, fsync=False)
    r.start()
    r.put("samples", sample_block(0))
    time.sleep(0.2)
    r.stop()
    live = next(tmp_path.glob("*.mcap"))
    assert claim_huge_chunks(live) >= 1
    with pytest.raises(RecordingError, match=r"claims 1,099,511,627,776 bytes .* 64 MiB"):
        read_live_recording(live)
    sim = tmp_path / "sim.mcap"
    write_recording(sim, simulated_recording(TwinSettings(duration_s=0.2), load_params()))
    assert claim_huge_chunks(sim) >= 1
    with pytest.raises(RecordingError, match=rf"{sim.name}: a chunk claims 1,099,511,627,776"):
        read_recording(sim)
