"""Recordings as MCAP files: JSON messages with JSON Schemas (Foxglove plots them), zstd chunks.

Channels: ``/sensors`` (one message per sample), ``/truth`` (the twin's true states, simulated
runs only). Metadata records: ``boomstate`` (software version), ``crane_params`` (the model's
parameters, SI), ``twin`` (the twin's settings and seed). Message log_time is the receive time;
for a simulated run that is the sensor time.
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zstandard
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.writer import CompressionType, Writer

from appliance import __version__
from appliance.errors import RecordingError
from appliance.types import (
    CHANNEL_UNITS,
    CHANNELS,
    SENSOR_DTYPE,
    STATE_NAMES,
    STATE_UNITS,
    TRUTH_DTYPE,
)

SENSORS_TOPIC, TRUTH_TOPIC = "/sensors", "/truth"
PROFILE = "boomstate"

#: what the mcap library raises on a damaged or cut-off file
MCAP_READ_ERRORS = (McapError, ValueError, EOFError, OSError, struct.error, KeyError,
                    OverflowError, zstandard.ZstdError)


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


def _encode(rows: np.ndarray) -> list[bytes]:
    """One compact JSON object per row; NaN becomes null; floats keep every bit (repr)."""
    names = rows.dtype.names
    cols = [rows[n].tolist() for n in names]
    out = []
    for values in zip(*cols, strict=True):
        parts = []
        for n, x in zip(names, values, strict=True):
            if isinstance(x, float) and not math.isfinite(x):
                parts.append(f'"{n}":null')
            else:
                parts.append(f'"{n}":{x!r}')
        out.append(("{" + ",".join(parts) + "}").encode())
    return out


def write_recording(path: str | Path, rec: Recording, log_time_ns: np.ndarray | None = None):
    """Write ``rec`` as MCAP. log_time defaults to the sensor time (right for simulated runs)."""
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


def _decode(datas: list[bytes], dtype: np.dtype, topic: str, origin: str) -> np.ndarray:
    """JSON messages -> structured array, in one parse; names the message and field on error."""
    try:
        rows = json.loads(b"[" + b",".join(datas) + b"]")
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        for i, d in enumerate(datas):
            try:
                json.loads(d)
            except (json.JSONDecodeError, UnicodeDecodeError):
                raise RecordingError(f"{origin}: {topic} message {i} is not JSON") from e
        raise RecordingError(f"{origin}: {topic} is not JSON") from e
    out = np.zeros(len(rows), dtype=dtype)
    for name in dtype.names:
        try:
            col = [r[name] for r in rows]
        except KeyError:
            i = next(i for i, r in enumerate(rows) if name not in r)
            raise RecordingError(f"{origin}: {topic} message {i} has no field '{name}'") from None
        except TypeError:
            i = next(i for i, r in enumerate(rows) if not isinstance(r, dict))
            raise RecordingError(f"{origin}: {topic} message {i} is not an object") from None
        try:
            out[name] = np.array(col, dtype=dtype[name])
        except (TypeError, ValueError, OverflowError):
            i = next(i for i, x in enumerate(col)
                     if not (x is None and dtype[name].kind == "f")
                     and not isinstance(x, int | float) or isinstance(x, bool))
            raise RecordingError(f"{origin}: {topic} message {i} field '{name}' is not a "
                                 f"number: {col[i]!r}") from None
    return out


def read_recording(path: str | Path) -> Recording:
    """Read a recording into arrays in one pass over the file."""
    path = Path(path)
    origin = str(path)
    try:
        fh = path.open("rb")
    except OSError as e:
        raise RecordingError(f"{origin}: cannot read: {e.strerror}") from e
    datas: dict[str, list[bytes]] = {SENSORS_TOPIC: [], TRUTH_TOPIC: []}
    metadata: dict[str, dict[str, str]] = {}
    with fh:
        try:
            # no record can be larger than the file: a damaged length fails fast
            size = path.stat().st_size
            reader = SeekingReader(fh, validate_crcs=True, record_size_limit=size)
            for _, channel, message in reader.iter_messages(log_time_order=False):
                if channel.topic in datas:
                    datas[channel.topic].append(message.data)
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        except MCAP_READ_ERRORS as e:
            raise RecordingError(f"{origin}: not a readable MCAP file: {e}") from e
    if not datas[SENSORS_TOPIC]:
        raise RecordingError(f"{origin}: no {SENSORS_TOPIC} messages")
    sensors = _decode(datas[SENSORS_TOPIC], SENSOR_DTYPE, SENSORS_TOPIC, origin)
    truth = (_decode(datas[TRUTH_TOPIC], TRUTH_DTYPE, TRUTH_TOPIC, origin)
             if datas[TRUTH_TOPIC] else None)
    return Recording(sensors=sensors, truth=truth, metadata=metadata)
