"""The recorder on its own: files rotate by time and size and on command, each complete."""

import time

import numpy as np
import pytest

from appliance.core.errors import RecordingError
from appliance.recording.blocks import SAMPLE_COLUMNS, Block
from appliance.recording.files import open_recording
from appliance.recording.json_mcap import write_recording
from appliance.recording.mcap_read import as_recording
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
        rec = open_recording(f).as_received()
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
    assert sum(len(open_recording(f).as_received().samples["seq"]) for f in files) == 3000


def test_an_appliance_recording_reads_as_an_ordinary_one(tmp_path):
    r = Recorder(tmp_path, flush_s=0.1, fsync=False)
    r.start()
    r.put("samples", sample_block(100))
    r.put("samples", sample_block(0))  # out of order blocks: rows come back sorted
    time.sleep(0.2)
    r.stop()
    rec = as_recording(open_recording(next(tmp_path.glob("*.mcap"))).as_received())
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
        open_recording(live).as_received()
    sim = tmp_path / "sim.mcap"
    write_recording(sim, simulated_recording(TwinSettings(duration_s=0.2), load_params()))
    assert claim_huge_chunks(sim) >= 1
    for decoder in ("fast", "mcap"):
        with pytest.raises(RecordingError, match=rf"{sim.name}: a chunk claims 1,099,511,6"):
            open_recording(sim, decoder)


def _samples_in(directory):
    return sorted(int(s) for f in sorted(directory.glob("*.mcap"))
                  for s in open_recording(f).as_received().samples["seq"])


def test_a_full_disk_abandons_the_file_says_so_and_recording_resumes_once_freed(
        tmp_path, monkeypatch):
    """ENOSPC while writing: the state says failed (recording still on), nothing raises,
    what comes meanwhile is dropped and counted; once the disk has room again a new file
    is opened and every later block is in it."""
    import errno
    import os

    from appliance.recording import recorder as rec_module

    full = {"on": False}
    real_fsync = os.fsync

    def fsync(fd):
        if full["on"]:
            raise OSError(errno.ENOSPC, "No space left on device")
        real_fsync(fd)

    monkeypatch.setattr(rec_module.os, "fsync", fsync)
    r = Recorder(tmp_path, flush_s=0.05, retry_s=0.2)
    r.start()
    r.put("samples", sample_block(0))
    wait_for(lambda: r.messages >= 1)
    full["on"] = True
    wait_for(lambda: r.state()["failed"] is not None)
    assert "No space left" in r.state()["failed"] and r.state()["recording"]
    r.put("samples", sample_block(100))  # while failed: lost, counted
    wait_for(lambda: r.state()["dropped"] >= 1)
    full["on"] = False
    wait_for(lambda: r.state()["failed"] is None and len(r.files) == 2)
    r.put("samples", sample_block(200))
    time.sleep(0.2)
    r.stop()
    assert r._thread.is_alive() is False
    got = _samples_in(tmp_path)
    assert set(range(200, 300)) <= set(got) and not set(range(100, 200)) & set(got)


def test_a_deleted_directory_is_made_again_and_recorded_into(tmp_path):
    import shutil

    d = tmp_path / "rec"
    r = Recorder(d, flush_s=0.05, retry_s=0.1, fsync=False)
    r.start()
    r.put("samples", sample_block(0))
    wait_for(lambda: r.messages >= 1)
    shutil.rmtree(d)
    wait_for(lambda: r.state()["failed"] is not None)
    assert "deleted while being written" in r.last_error
    wait_for(lambda: r.state()["failed"] is None and d.is_dir())
    r.put("samples", sample_block(100))
    time.sleep(0.2)
    r.stop()
    assert set(range(100, 200)) <= set(_samples_in(d))


def test_a_new_file_is_tried_soon_after_a_failure_then_less_and_less_often(tmp_path):
    """With the default retry_s (5 s) a deleted directory is recording again well within a
    second (the first try comes after FIRST_RETRY_S), while a fault that stays (the folder's
    place taken by a file) is tried at doubling intervals, not every quarter second."""
    import shutil

    from appliance.recording.recorder import FIRST_RETRY_S

    d = tmp_path / "rec"
    r = Recorder(d, flush_s=0.05, fsync=False)
    r.start()
    r.put("samples", sample_block(0))
    wait_for(lambda: r.messages >= 1)
    shutil.rmtree(d)
    wait_for(lambda: r.state()["failed"] is not None)
    t = time.monotonic()
    wait_for(lambda: r.state()["failed"] is None, timeout=4.0)
    assert time.monotonic() - t < 4 * FIRST_RETRY_S + 0.5
    shutil.rmtree(d)
    d.write_bytes(b"")  # the folder cannot be made again while this stands
    wait_for(lambda: r.state()["failed"] is not None)
    errors = r.errors
    time.sleep(2.0)  # tries after 0.25, 0.5 and 1 s more: three, where a fixed 0.25 made eight
    r.stop()
    assert r.errors - errors in range(1, 5)  # at least one try, at most four


def test_a_link_planted_at_the_next_name_is_not_written_through(tmp_path):
    """Names are predictable (time and a counter): a link planted at one is skipped, never
    followed, and what it points at is untouched."""
    target = tmp_path / "target"
    target.write_bytes(b"precious")
    d = tmp_path / "rec"
    d.mkdir()
    now = time.time()
    for s in range(-1, 4):
        stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime(now + s))
        (d / f"boomstate-{stamp}-000.mcap").symlink_to(target)
    r = Recorder(d, flush_s=0.05, fsync=False)
    r.start()
    r.put("samples", sample_block(0))
    time.sleep(0.2)
    r.stop()
    assert target.read_bytes() == b"precious"
    assert r.path is not None and not r.path.is_symlink() and r.path.name.endswith("-001.mcap")
    assert _samples_in_files([r.path]) == list(range(100))


def _samples_in_files(files):
    return sorted(int(s) for f in files for s in open_recording(f).as_received().samples["seq"])


def test_queues_are_bounded_and_count_what_they_drop(tmp_path):
    r = Recorder(tmp_path, fsync=False, max_queued=10)
    r.recording = True  # the thread not started: nothing drains the queues
    for k in range(25):
        r.put("samples", sample_block(k, 1))
        r.raw_udp(k, b"x", "10.0.0.1")
    assert len(r.q) == 10 and len(r.raw["udp"]) == 10
    assert r.state()["dropped"] == 30


def test_an_event_that_is_not_json_is_written_anyway(tmp_path):
    """A payload json cannot write (bytes) does not cost the file: it is written in repr."""
    r = Recorder(tmp_path, flush_s=0.05, fsync=False)
    r.start()
    r.put("event", {"event": "odd", "raw": b"\x00\xff", "recv_ns": 5})
    r.put("samples", sample_block(0))
    time.sleep(0.2)
    r.stop()
    assert r.state()["failed"] is None and r.errors == 0
    rec = open_recording(r.path).as_received()
    ev = next(e for e in rec.events if e["event"] == "odd")
    assert ev["raw"] == repr(b"\x00\xff") and ev["recv_ns"] != 5


def test_the_batch_writer_writes_what_add_message_writes():
    """appliance.recording.mcap_batch: the same file, byte for byte, as one add_message per
    message (chunks, message indexes, statistics, summary), with chunks closed by flushes
    as the recorder closes them (every second)."""
    import io

    from mcap.writer import CompressionType, Writer

    from appliance.recording.mcap_batch import BatchWriter

    rng = np.random.default_rng(2)
    batches = [(1 + k % 2, np.sort(rng.integers(0, 10**9, 50)), [rng.bytes(40) for _ in range(50)])
               for k in range(30)]
    files = []
    for batch in (False, True):
        out = io.BytesIO()
        w = (BatchWriter if batch else Writer)(out, compression=CompressionType.ZSTD,
                                               chunk_size=1 << 30)
        w.start(profile="x", library="y")
        sid = w.register_schema("s", "protobuf", b"d")
        ids = [w.register_channel(f"/c{i}", "protobuf", sid) for i in range(2)]
        for k, (ch, t, data) in enumerate(batches):
            if k % 7 == 6:
                w.flush()
            if batch:
                w.add_messages(ids[ch - 1], t, data)
            else:
                for ti, d in zip(t.tolist(), data, strict=True):
                    w.add_message(ids[ch - 1], log_time=ti, publish_time=ti, data=d)
        w.finish()
        files.append(out.getvalue())
    assert len(files[0]) > 50_000 and files[0] == files[1]
