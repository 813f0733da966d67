"""Any recording read with mcap's own reader, a decoder per message encoding: every topic into
arrays. Used through ``appliance.recording.files.open_recording``.

The appliance's recordings (appliance.recording.recorder) in both formats: 2, one protobuf
message per sample, step and frame (appliance.recording.rows), and 1, the msgpack column blocks
of earlier versions (appliance.recording.blocks); a file says which by its channels' message
encodings. Simulated recordings: the JSON ``/sensors`` and ``/truth`` messages
(appliance.recording.json_decode).

A file cut off while being written (power loss, ``kill -9``) is read up to its last complete
record and marked ``truncated``; a damaged one (bad CRC, broken record) is an error.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.exceptions import EndOfFile, McapError
from mcap.records import Channel, Chunk, Header, Message, Metadata
from mcap.stream_reader import StreamReader, breakup_chunk
from zstandard import ZstdError

from appliance.core.channels import CHANNELS, SENSOR_DTYPE, TRUTH_DTYPE
from appliance.core.errors import RecordingError
from appliance.recording.blocks import ESTIMATE_COLUMNS, SAMPLE_COLUMNS, decode_block, decode_raw
from appliance.recording.json_decode import decode_json_rows
from appliance.recording.json_mcap import SENSORS_TOPIC, TRUTH_TOPIC, Recording, paired
from appliance.recording.mcap_records import check_chunk_size
from appliance.recording.proto import CLASSES
from appliance.recording.recorder import PROFILE
from appliance.recording.rows import decode_estimates, decode_samples


@dataclass
class LiveRecording:
    """What an MCAP file holds, decoded: the appliance's samples and estimates as column
    dicts (concatenated blocks), raw frames as lists of (receive ns, bytes[, CAN id]), events
    and diagnostics as lists of dicts; a simulated file's samples and truth as rows."""

    samples: dict[str, np.ndarray]
    estimates: dict[str, np.ndarray]
    # per block (format 1) or step (format 2): first seq, rows, CRC of x and P
    estimate_crcs: list[tuple[int, int, int]]
    raw_udp: list[tuple[int, bytes, str]]  # (receive ns, datagram, sender)
    raw_can: list[tuple[int, int, bytes, int]]  # recv_ns, id, data, arrival_ns (0: none)
    events: list[dict]
    diagnostics: list[dict]
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    truncated: bool = False
    messages: int = 0
    format: int = 2
    counts: dict[str, int] = field(default_factory=dict)  # messages per topic
    profile: str = ""  # the MCAP header's: PROFILE for the appliance's files
    # a simulated recording's JSON samples and true states (SENSOR_DTYPE, TRUTH_DTYPE rows)
    sensor_rows: np.ndarray | None = None
    truth: np.ndarray | None = None


def _concat(blocks: list[dict], columns: dict) -> dict[str, np.ndarray]:
    out = {}
    for name, (shape, dtype, stored, _) in columns.items():
        if stored is None:
            continue
        parts = [b[name] for b in blocks]
        out[name] = np.concatenate(parts) if parts else np.zeros((0, *shape), dtype)
    return out


def read_mcap(path: str | Path) -> LiveRecording:
    """Every topic of an MCAP file, decoded by the messages' encodings (protobuf, msgpack,
    JSON)."""
    origin = str(path)
    try:
        fh = Path(path).open("rb")
    except OSError as e:
        raise RecordingError(f"{origin}: cannot read: {e.strerror}") from e
    topics: dict[int, tuple[str, str]] = {}  # channel id: (topic, message encoding)
    blocks: dict[str, list] = {"/samples": [], "/estimates": []}
    rows: dict[str, list[bytes]] = {"/samples": [], "/estimates": []}
    json_rows: dict[str, list[bytes]] = {SENSORS_TOPIC: [], TRUTH_TOPIC: []}
    rec = LiveRecording({}, {}, [], [], [], [], [])
    with fh:
        try:
            for r in _records(fh):
                if isinstance(r, Header):
                    rec.profile = r.profile
                elif isinstance(r, Channel):
                    topics[r.id] = (r.topic, r.message_encoding)
                    if r.message_encoding == "msgpack":
                        rec.format = 1
                elif isinstance(r, Metadata):
                    rec.metadata[r.name] = dict(r.metadata)
                elif isinstance(r, Message):
                    topic, enc = topics.get(r.channel_id, (None, ""))
                    rec.messages += 1
                    rec.counts[topic] = rec.counts.get(topic, 0) + 1
                    if enc == "protobuf":
                        _row(rec, rows, topic, r.data)
                    elif enc == "json" and topic in json_rows:
                        json_rows[topic].append(r.data)
                    elif enc == "msgpack" or topic in ("/events", "/diagnostics"):
                        _message(rec, blocks, topic, r.data)
        except EndOfFile:
            rec.truncated = True
        except RecordingError as e:
            raise RecordingError(f"{origin}: {e}") from None
        except (ZstdError, MemoryError) as e:
            raise RecordingError(f"{origin}: a chunk does not decompress ({e!r})") from None
        except (McapError, ValueError, KeyError, TypeError, struct.error) as e:
            if _cut_off(e):
                rec.truncated = True
            else:
                raise RecordingError(f"{origin}: not a readable recording: {e}") from e
    if json_rows[SENSORS_TOPIC]:
        _json_samples(rec, json_rows, origin)
    if rec.format == 1:
        rec.samples = _concat(blocks["/samples"], SAMPLE_COLUMNS)
        rec.estimates = _concat(blocks["/estimates"], ESTIMATE_COLUMNS)
        rec.estimate_crcs = [(int(b["seq"][0]), len(b["seq"]), b["crc"])
                             for b in blocks["/estimates"] if len(b["seq"])]
        return rec
    try:
        rec.samples = decode_samples(rows["/samples"])
        rec.estimates, crcs = decode_estimates(rows["/estimates"])
    except ValueError as e:
        raise RecordingError(f"{origin}: {e}") from None
    rec.estimate_crcs = [(int(s), 1, int(c))
                         for s, c in zip(rec.estimates["seq"], crcs, strict=True)]
    return rec


def _json_samples(rec: LiveRecording, messages: dict[str, list[bytes]], origin: str) -> None:
    sensors = decode_json_rows(messages[SENSORS_TOPIC], SENSOR_DTYPE, SENSORS_TOPIC, origin)
    truth = (decode_json_rows(messages[TRUTH_TOPIC], TRUTH_DTYPE, TRUTH_TOPIC, origin)
             if messages[TRUTH_TOPIC] else None)
    rec.sensor_rows, rec.truth = paired(sensors, truth, rec.truncated, origin)


def _row(rec: LiveRecording, rows: dict, topic: str | None, data: bytes) -> None:
    """A format-2 message: samples and steps kept for one decode of all of them at the end,
    raw frames decoded as they come."""
    if topic in rows:
        rows[topic].append(data)
    elif topic in ("/raw/udp", "/raw/can"):
        udp = topic == "/raw/udp"
        m = CLASSES["RawDatagrams" if udp else "RawCanFrames"]()
        try:
            m.ParseFromString(data)
        except Exception as e:  # protobuf's DecodeError, and what upb raises on garbage
            raise RecordingError(f"a {topic} message does not decode: {e}") from None
        side = m.sender if udp else m.id
        if not len(m.recv_ns) == len(m.data) == len(side):
            raise RecordingError(f"a {topic} message has {len(m.recv_ns)} receive times for "
                                 f"{len(m.data)} frames")
        if udp:
            rec.raw_udp += list(zip(m.recv_ns, m.data, m.sender, strict=True))
        else:
            arrival = m.arrival_ns if len(m.arrival_ns) == len(m.data) else [0] * len(m.data)
            rec.raw_can += list(zip(m.recv_ns, m.id, m.data, arrival, strict=True))


def _records(fh):
    """The file's records, each chunk's size checked before it is decompressed."""
    for r in StreamReader(fh, validate_crcs=True, emit_chunks=True).records:
        if isinstance(r, Chunk):
            check_chunk_size(r.uncompressed_size)
            yield from breakup_chunk(r, validate_crc=True)
        else:
            yield r


def _cut_off(e: Exception) -> bool:
    """mcap's stream reader reports a record cut short by the end of the file in several ways
    (an incomplete read surfaces as a struct or length error)."""
    return ("end of file" in str(e).lower() or isinstance(e.__cause__, EndOfFile)
            or isinstance(e, struct.error))  # a field read short: the file ends inside it


def _message(rec: LiveRecording, blocks: dict, topic: str | None, data: bytes) -> None:
    """A format-1 message (msgpack blocks), or a JSON one of either format."""
    if topic == "/samples":
        blocks[topic].append(decode_block(data, SAMPLE_COLUMNS))
    elif topic == "/estimates":
        blocks[topic].append(decode_block(data, ESTIMATE_COLUMNS))
    elif topic == "/raw/udp":
        b = decode_raw(data)
        peers = b.peers or [""] * len(b.frames)
        rec.raw_udp += list(zip(b.recv_ns.tolist(), b.frames, peers, strict=True))
    elif topic == "/raw/can":
        b = decode_raw(data)
        rec.raw_can += list(zip(b.recv_ns.tolist(), b.ids.tolist(), b.frames,
                                [0] * len(b.frames), strict=True))
    elif topic == "/events":
        rec.events.append(json.loads(data))
    elif topic == "/diagnostics":
        rec.diagnostics.append(json.loads(data))


def is_live_recording(path: str | Path) -> bool:
    """Whether an MCAP file was written by the appliance (its header's profile)."""
    try:
        with Path(path).open("rb") as fh:
            head = fh.read(8 + 9 + 4 + 64)
    except OSError:
        return False
    if len(head) < 21 or head[8] != 0x01:
        return False
    (n,) = struct.unpack_from("<I", head, 17)
    return head[21:21 + n] == PROFILE.encode()


def as_recording(rec: LiveRecording) -> Recording:
    """The decoded samples as an ordinary recording (one row per sequence number, in order),
    so ``info``, ``convert`` and ``estimate`` work on what the appliance recorded."""
    s = rec.samples
    seq, first = np.unique(s["seq"], return_index=True)
    rows = np.zeros(len(seq), dtype=SENSOR_DTYPE)
    rows["t_ns"], rows["seq"] = s["t_ns"][first], seq
    for i, c in enumerate(CHANNELS):
        rows[c] = s["values"][first, i]
    topics = {"/samples": len(s["seq"]), "/estimates": len(rec.estimates["seq"]),
              "/raw/udp": len(rec.raw_udp), "/raw/can": len(rec.raw_can),
              "/events": len(rec.events), "/diagnostics": len(rec.diagnostics),
              **{t: n for t, n in rec.counts.items()
                 if t in ("/log", "/crane", "/crane/measured")}}
    return Recording(sensors=rows, metadata=rec.metadata, truncated=rec.truncated,
                     topics={k: v for k, v in topics.items() if v})
