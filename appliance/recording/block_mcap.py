"""Reading the appliance's recordings (appliance.recording.recorder) back: every topic into arrays.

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
from mcap.records import Channel, Chunk, Message, Metadata
from mcap.stream_reader import StreamReader, breakup_chunk
from zstandard import ZstdError

from appliance.core.channels import CHANNELS, SENSOR_DTYPE
from appliance.core.errors import RecordingError
from appliance.recording.blocks import ESTIMATE_COLUMNS, SAMPLE_COLUMNS, decode_block, decode_raw
from appliance.recording.json_mcap import Recording
from appliance.recording.mcap_records import check_chunk_size
from appliance.recording.recorder import PROFILE


@dataclass
class LiveRecording:
    """samples and estimates as column dicts (concatenated blocks), raw frames as lists of
    (receive ns, bytes[, CAN id]), events and diagnostics as lists of dicts."""

    samples: dict[str, np.ndarray]
    estimates: dict[str, np.ndarray]
    estimate_crcs: list[tuple[int, int, int]]  # per block: first seq, rows, CRC of x and P
    raw_udp: list[tuple[int, bytes, str]]  # (receive ns, datagram, sender)
    raw_can: list[tuple[int, int, bytes]]
    events: list[dict]
    diagnostics: list[dict]
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    truncated: bool = False
    messages: int = 0


def _concat(blocks: list[dict], columns: dict) -> dict[str, np.ndarray]:
    out = {}
    for name, (shape, dtype, stored, _) in columns.items():
        if stored is None:
            continue
        parts = [b[name] for b in blocks]
        out[name] = np.concatenate(parts) if parts else np.zeros((0, *shape), dtype)
    return out


def read_live_recording(path: str | Path) -> LiveRecording:
    origin = str(path)
    try:
        fh = Path(path).open("rb")
    except OSError as e:
        raise RecordingError(f"{origin}: cannot read: {e.strerror}") from e
    topics: dict[int, str] = {}
    blocks: dict[str, list] = {"/samples": [], "/estimates": []}
    rec = LiveRecording({}, {}, [], [], [], [], [])
    with fh:
        try:
            for r in _records(fh):
                if isinstance(r, Channel):
                    topics[r.id] = r.topic
                elif isinstance(r, Metadata):
                    rec.metadata[r.name] = dict(r.metadata)
                elif isinstance(r, Message):
                    _message(rec, blocks, topics.get(r.channel_id), r.data)
        except EndOfFile:
            rec.truncated = True
        except RecordingError as e:
            raise RecordingError(f"{origin}: {e}") from None
        except (ZstdError, MemoryError) as e:
            raise RecordingError(f"{origin}: a chunk does not decompress ({e!r})") from None
        except (McapError, ValueError, KeyError, TypeError) as e:
            if _cut_off(e):
                rec.truncated = True
            else:
                raise RecordingError(f"{origin}: not a readable recording: {e}") from e
    rec.samples = _concat(blocks["/samples"], SAMPLE_COLUMNS)
    rec.estimates = _concat(blocks["/estimates"], ESTIMATE_COLUMNS)
    rec.estimate_crcs = [(int(b["seq"][0]), len(b["seq"]), b["crc"])
                         for b in blocks["/estimates"] if len(b["seq"])]
    return rec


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
    return "end of file" in str(e).lower() or isinstance(e.__cause__, EndOfFile)


def _message(rec: LiveRecording, blocks: dict, topic: str | None, data: bytes) -> None:
    rec.messages += 1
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
        rec.raw_can += list(zip(b.recv_ns.tolist(), b.ids.tolist(), b.frames, strict=True))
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
              "/events": len(rec.events), "/diagnostics": len(rec.diagnostics)}
    return Recording(sensors=rows, metadata=rec.metadata, truncated=rec.truncated,
                     topics={k: v for k, v in topics.items() if v})
