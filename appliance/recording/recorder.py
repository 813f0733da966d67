"""The recorder: everything the appliance sees and does, into MCAP files, on its own thread.

Every topic has its schema in the file (format 2: Foxglove and mcap's readers decode it as
it is), one message per sample, step or frame:

- ``/raw/udp``, ``/raw/can``: datagrams and CAN frames as received, with their receive
  times, a batch per write (protobuf ``boomstate.RawDatagrams``, ``boomstate.RawCanFrames``);
- ``/samples``: the decoded samples (``boomstate.Sample``: appliance.recording.proto);
- ``/estimates``: the estimation steps (``boomstate.Estimate``: state, sigma, NIS, flags,
  timing, the CRC of the full-precision state and covariance);
- ``/events``: every command, configuration change and loop event (JSON, with a JSON Schema);
- ``/log``: the same events as ``foxglove.Log``, for Foxglove's log panel;
- ``/diagnostics``: once a second, rates, latency percentiles and counters (JSON);
- ``/crane``: the crane drawn at 30 Hz in the estimated pose and in the one the position
  sensors give (``foxglove.SceneUpdate``: appliance.recording.scene), where the recorder is
  given the crane's parameters.

log_time is sensor time (ns): a sample's and a step's own ``t_ns``; a frame, an event or a
diagnostic is placed by its receive time less the receive-to-sensor offset of the latest
sample (they wait up to HOLD_S for the first samples; after that, or when the file closes
before any, their monotonic receive time is used). Samples, frames, events and diagnostics
hold their monotonic receive time too, a step its latency; the ``clock`` metadata maps
receive times to wall time.
Chunks are zstd-compressed and closed every ``flush_s`` (1 s), written and fsync'ed: a crash
loses at most the last flush interval. A new file starts every ``rotate_s`` or
``rotate_bytes``. Writing happens on the recorder's thread: the loop only appends to a deque,
bounded (``max_queued`` items each; more are dropped and counted).

No fault stops the recording for good: a file that cannot be written (a full disk, its
directory deleted, anything the writer raises) is abandoned, the fault is reported in
``state()`` (``failed``) and the log, and a new file is tried while recording is on: after
FIRST_RETRY_S (a deleted directory or a disk freed again loses little), then twice as long
after each failed try, up to every ``retry_s``. Files are created exclusively (never through
a link planted at the name), and the directory is synced when one is created or finished.
"""

from __future__ import annotations

import collections
import json
import logging
import os
import threading
import time
from pathlib import Path

from mcap.writer import CompressionType

from appliance import __version__
from appliance.core.channels import CHANNELS
from appliance.core.errors import RecordingError
from appliance.recording.foxglove import LOG_SCHEMA, log_message
from appliance.recording.mcap_batch import BatchWriter
from appliance.recording.proto import CLASSES, schema_data
from appliance.recording.rows import FORMAT, encode_estimates, encode_samples
from appliance.recording.scene import SCHEMA as SCENE_SCHEMA
from appliance.recording.scene import CraneScene

log = logging.getLogger("boomstate.recorder")

PROFILE = "boomstate-appliance"
ENCODE = {"samples": encode_samples, "estimates": encode_estimates}
#: how long frames and events wait for the first samples to place them in sensor time; after
#: that (a source that sends nothing decodable) they are written at their receive time
HOLD_S = 5.0
#: the first try at a new file after a failure (s); each failed try doubles the wait
FIRST_RETRY_S = 0.25
#: the raw frames' queues: (kind, message, its fields in the order raw_udp / raw_can queue them)
RAW_COLUMNS = (("udp", "RawDatagrams", ("recv_ns", "sender", "data")),
               ("can", "RawCanFrames", ("recv_ns", "id", "data", "arrival_ns")))
TOPICS = {  # topic: (message encoding, schema name, description)
    "/raw/udp": ("protobuf", "boomstate.RawDatagrams", "datagrams as received"),
    "/raw/can": ("protobuf", "boomstate.RawCanFrames", "CAN frames as received"),
    "/samples": ("protobuf", "boomstate.Sample", "decoded samples"),
    "/estimates": ("protobuf", "boomstate.Estimate", "estimation steps"),
    "/events": ("json", "boomstate.Event", "commands, configuration changes, loop events"),
    "/log": ("protobuf", "foxglove.Log", "the events, for a log panel"),
    "/diagnostics": ("json", "boomstate.Diagnostics", "rates, latency, counters"),
    "/crane": ("protobuf", "foxglove.SceneUpdate", "the crane, estimated and measured pose"),
    "/crane/measured": ("protobuf", "boomstate.PoseReading", "the position sensors' angles"),
}
#: Foxglove's schemas in the file: name, the FileDescriptorSet
FOXGLOVE_SCHEMAS = {"foxglove.Log": LOG_SCHEMA, "foxglove.SceneUpdate": SCENE_SCHEMA}


def schema_record(topic: str) -> tuple[str, bytes]:
    """A topic's schema as a recording (and the live view) carries it: (schema encoding,
    data): a JSON Schema for the JSON topics, a FileDescriptorSet for the protobuf ones."""
    enc, schema, desc = TOPICS[topic]
    if enc == "json":
        return "jsonschema", json.dumps({"title": schema, "description": desc,
                                         "type": "object"}).encode()
    return "protobuf", FOXGLOVE_SCHEMAS.get(schema) or schema_data()


class Recorder:
    """Writes recordings into ``directory`` while ``recording`` is on."""

    def __init__(self, directory: str | Path, metadata: dict[str, dict] | None = None,
                 rotate_s: float = 600.0, rotate_bytes: float = 256e6, flush_s: float = 1.0,
                 fsync: bool = True, retry_s: float = 5.0, max_queued: int = 200_000,
                 scene: CraneScene | None = None):
        self.directory = Path(directory)
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise RecordingError(f"{self.directory}: cannot create: {e.strerror}") from e
        if not os.access(self.directory, os.W_OK):
            raise RecordingError(f"{self.directory}: not writable")
        self.metadata = metadata or {}
        self.scene = scene
        self.rotate_s, self.rotate_bytes = rotate_s, rotate_bytes
        self.flush_s, self.fsync = flush_s, fsync
        self.retry_s, self.max_queued = retry_s, max_queued
        self._retry_delay = min(FIRST_RETRY_S, retry_s)
        self.failed: str | None = None  # the fault that abandoned the last file, until a new one
        self._retry_at = 0.0
        # items dropped per queue (full), and while failed: each has one writer thread
        self.dropped = {"q": 0, "udp": 0, "can": 0, "failed": 0}
        self.q: collections.deque = collections.deque()
        self.raw = {"udp": collections.deque(), "can": collections.deque()}
        self.recording = False
        self.path: Path | None = None
        self.files: list[Path] = []
        self.started_ns = 0
        self.bytes = 0
        self.messages = 0
        self.errors = 0
        self.cpu_s = 0.0
        self.last_error = ""
        self._fh = None
        self._w: BatchWriter | None = None
        self._ids: dict[str, int] = {}
        self._offset: int | None = None  # receive less sensor time of the latest sample (ns)
        self._opened = 0.0
        self._control: collections.deque = collections.deque()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)

    # ---- called from other threads (each call is one deque append) --------------------

    def put(self, kind: str, payload) -> None:
        """From the loop: ("samples" | "estimates", column block) or ("event", dict)."""
        if self.recording:
            self._push(self.q, "q", (kind, time.monotonic_ns(), payload))

    def diagnostics(self, d: dict) -> None:
        if self.recording:
            self._push(self.q, "q", ("diagnostics", time.monotonic_ns(), d))

    def raw_udp(self, recv_ns: int, data: bytes, peer: str = "") -> None:
        if self.recording:
            self._push(self.raw["udp"], "udp", (recv_ns, peer, data))

    def raw_can(self, recv_ns: int, can_id: int, data: bytes, arrival_ns: int = 0) -> None:
        """A CAN frame read at recv_ns; arrival_ns its interface's timestamp (0: none), from
        which the source unwraps the cycle counter (so replay does too)."""
        if self.recording:
            self._push(self.raw["can"], "can", (recv_ns, can_id, data, arrival_ns))

    def _push(self, dq: collections.deque, name: str, item) -> None:
        if len(dq) < self.max_queued:
            dq.append(item)
        else:  # the writer is behind (a stalled disk): drop, count, never grow without end
            self.dropped[name] += 1

    def command(self, what: str) -> None:
        """"start", "stop" or "rotate": carried out on the recorder's thread."""
        if what not in ("start", "stop", "rotate"):
            raise ValueError(f"unknown recorder command {what!r}")
        if what in ("start", "stop"):  # from now on, puts are kept or dropped
            self.recording = what == "start"
        self._control.append(what)

    def state(self) -> dict:
        return {"recording": self.recording, "file": str(self.path) if self.path else None,
                "bytes": self.bytes, "messages": self.messages,
                "duration_s": (time.monotonic_ns() - self.started_ns) / 1e9
                if self.path else 0.0, "errors": self.errors, "files": len(self.files),
                "failed": self.failed, "dropped": sum(self.dropped.values()),
                "cpu_s": self.cpu_s}

    # ---- the thread -------------------------------------------------------------------

    def start(self, recording: bool = True) -> None:
        if recording:
            self.command("start")
        self._thread.start()

    def alive(self) -> bool:
        """Whether the thread runs, or has not been started yet (it then cannot have died)."""
        return self._thread.is_alive() or self._thread.ident is None

    def stop(self) -> None:
        """Write what is queued, finish the file (summary and footer) and stop the thread."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=10.0)

    def _run(self) -> None:
        last_flush = time.monotonic()
        while True:
            stopping = self._stop.wait(0.1)
            try:
                while self._control:
                    self._do(self._control.popleft())
                self._retry()
                self._write_pending(final=stopping)
                if self._w is not None and (stopping or time.monotonic() - last_flush
                                            >= self.flush_s):
                    self._flush()
                    last_flush = time.monotonic()
                    self._maybe_rotate()
            except Exception as e:  # noqa: BLE001 (no fault may end the thread: see above)
                self._fail(e)
            self.cpu_s = time.thread_time()  # this thread's own CPU time: the recorder's cost
            if stopping:
                try:
                    self._close()
                except Exception as e:  # noqa: BLE001
                    self._fail(e)
                return

    def _fail(self, e: Exception) -> None:
        self.errors += 1
        self.last_error = self.failed = str(e) or type(e).__name__
        log.error("recording failed: %s; a new file is tried in %g s, then every %g s at "
                  "most", self.failed, self._retry_delay, self.retry_s)
        self._abandon()
        self._retry_at = time.monotonic() + self._retry_delay
        self._retry_delay = min(2.0 * self._retry_delay, self.retry_s)

    def _retry(self) -> None:
        """While recording is on and the last file was abandoned: a new one, when due."""
        if self.failed is None or not self.recording or self._w is not None \
                or time.monotonic() < self._retry_at:
            return
        self._retry_at = time.monotonic() + self._retry_delay
        self.directory.mkdir(parents=True, exist_ok=True)  # it may have been deleted
        self._open()
        log.info("recording resumed after: %s", self.failed)
        self.failed = None
        self._retry_delay = min(FIRST_RETRY_S, self.retry_s)

    def _do(self, what: str) -> None:
        if what == "start" and self._w is None:
            self._open()
        elif what == "stop":
            self._write_pending()
            self._close()
        elif what == "rotate" and self._w is not None:
            self._write_pending()
            self._close()
            self._open()

    def _open(self) -> None:
        stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime())
        k = 0  # names sort in the order written: time, then a counter within the second
        while True:
            path = self.directory / f"boomstate-{stamp}-{k:03d}.mcap"
            try:  # exclusively: never through a link, or over a file, planted at the name
                fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW
                             | os.O_CLOEXEC, 0o640)
                break
            except FileExistsError:
                k += 1
        self._fh = os.fdopen(fd, "wb")
        w = BatchWriter(self._fh, compression=CompressionType.ZSTD, chunk_size=4 << 20)
        w.start(profile=PROFILE, library=f"boomstate {__version__}")
        meta = {"boomstate": {"version": __version__, "format": str(FORMAT)},
                "clock": {"monotonic_ns": str(time.monotonic_ns()),
                          "wall_ns": str(time.time_ns())},
                "channels": {"values": ",".join(CHANNELS)}, **self.metadata}
        for name in sorted(meta):
            w.add_metadata(name, {k: v if isinstance(v, str) else json.dumps(v)
                                  for k, v in meta[name].items()})
        self._ids = {}
        schemas: dict[str, int] = {}
        for topic, (enc, schema, _) in TOPICS.items():
            if schema not in schemas:
                schemas[schema] = w.register_schema(schema, *schema_record(topic))
            self._ids[topic] = w.register_channel(topic, enc, schemas[schema])
        self._w, self.path = w, path
        self.files.append(path)
        self.started_ns = time.monotonic_ns()
        self._opened = time.monotonic()
        self.bytes = 0
        self._sync_directory()
        log.info("recording to %s", path)

    def _sync_directory(self) -> None:
        """The file's name made durable with its data (a crash would otherwise lose it)."""
        if not self.fsync:
            return
        fd = os.open(self.directory, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)

    def _write_pending(self, final: bool = True) -> None:
        w = self._w
        if w is None:  # stopped, or failed until the next try: what came meanwhile is lost
            if self.failed is not None:
                self.dropped["failed"] += len(self.q) + sum(len(d) for d in self.raw.values())
            self.q.clear()
            for d in self.raw.values():
                d.clear()
            return
        if self._offset is None:  # the receive-to-sensor offset, from the first samples
            first = next((p for k, _, p in self.q if k == "samples" and len(p["t_ns"])), None)
            if first is not None:
                self._offset = int(first["recv_ns"][0] - first["t_ns"][0])
            elif not final and time.monotonic() - self._opened < HOLD_S:
                return  # kept until the first samples place them in sensor time
        for _ in range(len(self.q)):
            kind, now, payload = self.q.popleft()
            if kind in ENCODE:
                t = payload["t_ns"]
                messages = ENCODE[kind](payload)
                self._w.add_messages(self._ids[f"/{kind}"], t, messages)
                self.messages += len(messages)
                if kind == "samples" and len(t):
                    self._offset = int(payload["recv_ns"][-1] - t[-1])
                if self.scene is not None:
                    if kind == "samples":
                        self.scene.samples(payload)
                    else:
                        for ts, scene, reading in self.scene.estimates(payload):
                            self._add("/crane", ts, scene)
                            self._add("/crane/measured", ts, reading)
            else:
                body = {**payload, "recv_ns": now}
                topic = "/events" if kind == "event" else "/diagnostics"
                self._add(topic, self._sensor_ns(now), json.dumps(body, default=repr).encode())
                if kind == "event":
                    t = self._sensor_ns(now)
                    self._add("/log", t, log_message(body, t))
        for kind, name, cols in RAW_COLUMNS:
            dq = self.raw[kind]
            rows = [dq.popleft() for _ in range(len(dq))]
            if rows:
                batch = dict(zip(cols, zip(*rows, strict=True), strict=True))
                self._add(f"/raw/{kind}", self._sensor_ns(batch["recv_ns"][0]),
                          CLASSES[name](**batch).SerializeToString())

    def _sensor_ns(self, recv_ns: int) -> int:
        """Sensor time of a receive time, by the latest sample's offset."""
        return max(recv_ns - self._offset, 0) if self._offset is not None else recv_ns

    def _add(self, topic: str, log_ns: int, data: bytes) -> None:
        self._w.add_message(self._ids[topic], log_time=log_ns, publish_time=log_ns, data=data)
        self.messages += 1

    def _flush(self) -> None:
        self._w.flush()
        if self.fsync:
            os.fsync(self._fh.fileno())
        self.bytes = self._fh.tell()
        if os.fstat(self._fh.fileno()).st_nlink == 0:
            raise RecordingError(f"{self.path}: deleted while being written")

    def _maybe_rotate(self) -> None:
        age = (time.monotonic_ns() - self.started_ns) / 1e9
        if age >= self.rotate_s or self.bytes >= self.rotate_bytes:
            self._close()
            self._open()

    def _close(self) -> None:
        if self._w is None:
            return
        self._w.finish()
        self._fh.flush()
        if self.fsync:
            os.fsync(self._fh.fileno())
        self.bytes = self._fh.tell()
        self._fh.close()
        self._sync_directory()
        log.info("recording closed: %s (%.1f MB)", self.path, self.bytes / 1e6)
        self._w = self._fh = None

    def _abandon(self) -> None:
        try:
            if self._fh is not None:
                self._fh.close()
        except OSError:
            pass
        self._w = self._fh = None
