"""Recordings as MCAP files: JSON messages with JSON Schemas (Foxglove plots them), zstd chunks.

Channels: ``/sensors`` (one message per sample), ``/truth`` (the twin's true states, simulated
runs only). Metadata records: ``boomstate`` (software version), ``crane_params`` (the model's
parameters, SI), ``twin`` (the twin's settings and seed). Message log_time is the receive time;
for a simulated run that is the sensor time.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import orjson
import zstandard
from mcap.opcode import Opcode
from mcap.writer import CompressionType, Writer

from appliance import __version__
from appliance.core.channels import (
    CHANNEL_UNITS,
    CHANNELS,
    SENSOR_DTYPE,
    STATE_NAMES,
    STATE_UNITS,
    TRUTH_DTYPE,
)
from appliance.core.errors import RecordingError
from appliance.recording.json_rows import PARSE_THREADS, RowReader, parallel
from appliance.recording.mcap_records import (
    Truncated,
    chunk_messages,
    metadata_record,
    open_chunk,
    record_string,
    top_records,
)
from appliance.recording.mcap_scan import gather_payloads

SENSORS_TOPIC, TRUTH_TOPIC = "/sensors", "/truth"
PROFILE = "boomstate"


def _number(unit: str, nullable: bool) -> dict:
    return {"type": ["number", "null"] if nullable else "number", "description": f"[{unit}]"}


SENSORS_SCHEMA = {
    "title": "boomstate.Sensors",
    "description": "One sample of the crane's sensors, SI units; null = channel absent",
    "type": "object",
    "properties": {
        "t_ns": {"type": "integer", "description": "sensor timestamp [ns]"},
        "seq": {"type": "integer", "description": "sample sequence number"},
        **{c: _number(CHANNEL_UNITS[c], True) for c in CHANNELS},
    },
    "required": ["t_ns", "seq", *CHANNELS],
}

TRUTH_SCHEMA = {
    "title": "boomstate.Truth",
    "description": "The digital twin's true state at a sample",
    "type": "object",
    "properties": {
        "t_ns": {"type": "integer", "description": "sensor timestamp [ns]"},
        **{s: _number(STATE_UNITS[s], False) for s in STATE_NAMES},
        **{c: _number("Pa", False) for c in ("p1a", "p1b", "p2a", "p2b")},
        "u1": _number("spool command, -1..1", False),
        "u2": _number("spool command, -1..1", False),
    },
    "required": ["t_ns", *STATE_NAMES, "p1a", "p1b", "p2a", "p2b", "u1", "u2"],
}


@dataclass
class Recording:
    """A recording in memory: structured arrays (SENSOR_DTYPE, TRUTH_DTYPE) and metadata."""

    sensors: np.ndarray
    truth: np.ndarray | None = None
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    truncated: bool = False  # read from a file that was cut off (power loss)
    topics: dict[str, int] = field(default_factory=dict)  # message counts, when not /sensors


def _encode(rows: np.ndarray) -> list[bytes]:
    """One compact JSON object per row; NaN becomes null; floats round-trip exactly."""
    names = rows.dtype.names
    cols = [rows[n].tolist() for n in names]
    return [orjson.dumps(dict(zip(names, values, strict=True)))
            for values in zip(*cols, strict=True)]


def write_recording(path: str | Path, rec: Recording, log_time_ns: np.ndarray | None = None,
                    extra: list[tuple[str, dict, np.ndarray]] | None = None) -> None:
    """Write ``rec`` as MCAP; ``extra`` adds topics as (topic, JSON schema, structured rows),
    one row per sample. log_time defaults to the sensor time (right for simulated runs)."""
    path = Path(path)
    try:
        fh = path.open("wb")
    except OSError as e:
        raise RecordingError(f"{path}: cannot write: {e.strerror}") from e
    with fh:
        w = Writer(fh, compression=CompressionType.ZSTD)
        w.start(profile=PROFILE, library=f"boomstate {__version__}")
        meta = {"boomstate": {"version": __version__}, **rec.metadata}
        for name in sorted(meta):
            w.add_metadata(name, {k: str(v) for k, v in meta[name].items()})
        topics = [(SENSORS_TOPIC, SENSORS_SCHEMA, rec.sensors)]
        if rec.truth is not None:
            topics.append((TRUTH_TOPIC, TRUTH_SCHEMA, rec.truth))
        topics += extra or []
        ids = {}
        for topic, schema, _ in topics:
            sid = w.register_schema(schema["title"], "jsonschema",
                                    json.dumps(schema, sort_keys=True).encode())
            ids[topic] = w.register_channel(topic, "json", sid)
        times = rec.sensors["t_ns"] if log_time_ns is None else log_time_ns
        encoded = [(ids[t], _encode(rows)) for t, _, rows in topics]
        for k in range(rec.sensors.shape[0]):
            lt = int(times[k])
            for cid, msgs in encoded:
                if k < len(msgs):
                    w.add_message(cid, log_time=lt, data=msgs[k], publish_time=lt, sequence=k)
        w.finish()


def _fast_chunks(records: list[tuple[int, bytes]], topics: dict[int, str],
                 wanted: dict[str, np.dtype]) -> dict[str, np.ndarray] | None:
    """The wanted topics of a file whose channels are all known before its second chunk
    (our writer's files), read a chunk at a time on the reader's threads: each thread
    decompresses, splits and parses its share of chunks into small tables with buffers it
    reuses, so the whole file is never held as text. None when the file is not in that form
    (a channel or message outside the chunks, a message not in RowReader's form): the caller
    reads it the general way."""
    chunks = [c for op, c in records if op == Opcode.CHUNK]
    seen_chunk = False
    for op, _ in records:
        seen_chunk = seen_chunk or op == Opcode.CHUNK
        if op == Opcode.MESSAGE or op == Opcode.CHANNEL and seen_chunk:
            return None
    if not chunks:
        return None
    first = open_chunk(chunks[0])
    chunk_messages(first, topics, {})  # learns its channels
    known = dict(topics)
    readers = {t: RowReader(d) for t, d in wanted.items()}
    cids = {cid: t for cid, t in known.items() if t in wanted}

    def read_share(share: list[bytes]) -> list[dict[str, np.ndarray]] | None:
        scratch, out = np.empty(0, np.uint8), []
        for content in share:
            chunk = first if content is chunks[0] else open_chunk(content)
            ops = chunk.ops[:chunk.count]
            buf = np.frombuffer(chunk.data, np.uint8)
            for k in np.flatnonzero(ops == Opcode.CHANNEL):
                (cid,) = struct.unpack_from("<H", chunk.data, chunk.starts[k])
                if known.get(cid) != record_string(chunk.data, int(chunk.starts[k]) + 4)[0]:
                    return None
            at = chunk.starts[:chunk.count][ops == Opcode.MESSAGE]
            ids = set(np.unique(buf[at].astype(np.int64) | (buf[at + 1].astype(np.int64) << 8))
                      .tolist())
            if ids - set(known):
                raise RecordingError(f"a message refers to unknown channel {min(ids - set(known))}")
            if scratch.shape[0] < len(chunk.data):
                scratch = np.empty(len(chunk.data), np.uint8)
            tables = {}
            for cid, topic in cids.items():
                if cid not in ids:
                    continue
                m, w = gather_payloads(buf, chunk.starts, chunk.ends, chunk.ops, chunk.count,
                                       cid, scratch)
                if m < 0:
                    raise RecordingError("a message record is too short")
                ints, floats = readers[topic].tables(m)
                if not readers[topic].parse(scratch[:w], ints, floats):
                    return None
                tables[topic] = readers[topic].rows(ints, floats)
            out.append(tables)
        return out

    parts = max(1, min(PARSE_THREADS, len(chunks)))
    step = -(-len(chunks) // parts)
    shares = parallel(read_share, [chunks[a:a + step] for a in range(0, len(chunks), step)])
    if any(s is None for s in shares):
        return None
    pieces = [t for share in shares for t in share]
    return {topic: np.concatenate([p[topic] for p in pieces if topic in p])
            for topic in wanted if any(topic in p for p in pieces)}


def read_fast(path: str | Path) -> Recording | None:
    """The fast decoder of a simulated recording (the twin's and ``convert``'s files, in this
    writer's exact form): MCAP records split by hand, chunks on the reader's threads, JSON
    parsed by a numba kernel. None where the file is in any other form (another writer's
    JSON, messages outside chunks, no ``/sensors``): appliance.recording.files then reads it
    with mcap's own reader. Used only through ``open_recording``.

    A file cut off mid-write (no footer) is read up to its last complete chunk and marked
    ``truncated``; a damaged file (a failed CRC, a broken record) is an error.
    """
    path = Path(path)
    origin = str(path)
    try:
        fh = path.open("rb")
        size = path.stat().st_size
    except OSError as e:
        raise RecordingError(f"{origin}: cannot read: {e.strerror}") from e
    metadata: dict[str, dict[str, str]] = {}
    topics: dict[int, str] = {}
    truncated = False
    records: list[tuple[int, bytes]] = []
    with fh:
        try:
            records.extend(top_records(fh, size))
        except Truncated:
            truncated = True
        except (struct.error, UnicodeDecodeError, OSError) as e:
            raise RecordingError(f"{origin}: not a readable MCAP file: {e}") from e
        except RecordingError as e:
            raise RecordingError(f"{origin}: {e}") from e
    try:
        for op, content in records:
            if op == Opcode.METADATA:
                name, values = metadata_record(content)
                metadata[name] = values
            elif op == Opcode.CHANNEL:
                (cid,) = struct.unpack_from("<H", content, 0)
                topics[cid], _ = record_string(content, 4)
        fast = _fast_chunks(records, dict(topics), {SENSORS_TOPIC: SENSOR_DTYPE,
                                                    TRUTH_TOPIC: TRUTH_DTYPE})
    except (struct.error, UnicodeDecodeError, zstandard.ZstdError, IndexError,
            MemoryError) as e:
        raise RecordingError(f"{origin}: not a readable MCAP file: {e!r}") from e
    except RecordingError as e:
        raise RecordingError(f"{origin}: {e}") from e
    if fast is None or fast.get(SENSORS_TOPIC) is None:
        return None
    sensors, truth = paired(fast[SENSORS_TOPIC], fast.get(TRUTH_TOPIC), truncated, origin)
    return Recording(sensors=sensors, truth=truth, metadata=metadata, truncated=truncated)


def paired(sensors: np.ndarray, truth: np.ndarray | None, truncated: bool,
           origin: str) -> tuple[np.ndarray, np.ndarray | None]:
    """A sample's sensors and its truth, row for row; a file cut off between the two messages
    of a sample loses that sample."""
    if truth is not None and truth.shape[0] != sensors.shape[0] and truncated:
        n = min(truth.shape[0], sensors.shape[0])
        sensors, truth = sensors[:n], truth[:n]
    if truth is not None and truth.shape[0] != sensors.shape[0]:
        raise RecordingError(f"{origin}: {truth.shape[0]} {TRUTH_TOPIC} messages for "
                             f"{sensors.shape[0]} {SENSORS_TOPIC} messages")
    return sensors, truth
