"""MCAP at the record level, for the recording reader's fast path: top-level records read as
they lie in the file, chunks decompressed, checked and split into records in numba
(appliance.recording.mcap_scan), message payloads gathered per channel.

A file cut off mid-write ends inside a record: ``top_records`` raises ``Truncated`` there, and
the reader keeps what came before.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

import numpy as np
import zstandard
from mcap.opcode import Opcode

from appliance.core.errors import RecordingError
from appliance.recording.mcap_scan import gather_payloads, scan_records

MAGIC = b"\x89MCAP0\r\n"


def record_string(buf: bytes, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    end = pos + 4 + n
    if end > len(buf):
        raise RecordingError("a string runs past the end of its record")
    return buf[pos + 4:end].decode(), end


def metadata_record(content: bytes) -> tuple[str, dict[str, str]]:
    name, pos = record_string(content, 0)
    (nbytes,) = struct.unpack_from("<I", content, pos)
    pos, end, out = pos + 4, pos + 4 + nbytes, {}
    while pos < end:
        k, pos = record_string(content, pos)
        v, pos = record_string(content, pos)
        out[k] = v
    return name, out


@dataclass
class Chunk:
    """A chunk record decompressed and split into its records (see mcap_scan)."""

    data: bytes
    starts: np.ndarray
    ends: np.ndarray
    ops: np.ndarray
    count: int


#: the largest chunk either reader decompresses: the recorder's close at 4 MiB, mcap's writer
#: at 1 MiB; a file's chunk may claim any size up to 2^64, and would be given it
MAX_CHUNK_BYTES = 64 << 20


def check_chunk_size(usize: int) -> None:
    """RecordingError for a chunk that claims more than MAX_CHUNK_BYTES uncompressed."""
    if usize > MAX_CHUNK_BYTES:
        raise RecordingError(f"a chunk claims {usize:,} bytes uncompressed, over the reader's "
                             f"limit of {MAX_CHUNK_BYTES >> 20} MiB (the file is damaged or "
                             "not one of ours)")


def open_chunk(content: bytes) -> Chunk:
    """Decompress and check one chunk record's content and find its records (no Python
    object per record; run on the reader's threads)."""
    _, _, usize, crc = struct.unpack_from("<QQQI", content, 0)
    check_chunk_size(usize)
    compression, pos = record_string(content, 28)
    (dlen,) = struct.unpack_from("<Q", content, pos)
    packed = content[pos + 8:pos + 8 + dlen]
    if len(packed) != dlen:
        raise RecordingError("a chunk is shorter than it says")
    if compression == "zstd":
        try:
            data = zstandard.ZstdDecompressor().decompress(packed, max_output_size=usize)
        except zstandard.ZstdError as e:
            raise RecordingError(f"a chunk does not decompress ({e})") from None
    elif compression == "":
        data = packed
    else:
        raise RecordingError(f"unsupported chunk compression {compression!r}")
    if len(data) != usize or (crc and zlib.crc32(data) != crc):
        raise RecordingError("a chunk fails its CRC check (the file is damaged)")
    cap = len(data) // 9 + 1
    starts, ends = np.empty(cap, np.int64), np.empty(cap, np.int64)
    ops = np.empty(cap, np.uint8)
    count = scan_records(np.frombuffer(data, dtype=np.uint8), starts, ends, ops)
    if count < 0:
        raise RecordingError("a record runs past the end of its chunk")
    return Chunk(data, starts, ends, ops, count)


def chunk_messages(chunk: Chunk, topics: dict[int, str], out: dict[str, list[bytes]]):
    """Learn the chunk's channels; append, per wanted topic, the chunk's messages as one
    comma-separated run of JSON payloads (and their count)."""
    data, starts, ops, count = chunk.data, chunk.starts, chunk.ops, chunk.count
    buf = np.frombuffer(data, dtype=np.uint8)
    for k in np.flatnonzero(ops[:count] == Opcode.CHANNEL):
        (cid,) = struct.unpack_from("<H", data, starts[k])
        topics[cid], _ = record_string(data, int(starts[k]) + 4)
    at = starts[:count][ops[:count] == Opcode.MESSAGE]
    used = set(np.unique(buf[at].astype(np.int64) | (buf[at + 1].astype(np.int64) << 8))
               .tolist())
    if used - set(topics):
        raise RecordingError(f"a message refers to unknown channel {min(used - set(topics))}")
    scratch = np.empty(len(data), np.uint8)
    for cid, topic in topics.items():
        if topic not in out or cid not in used:
            continue
        m, w = gather_payloads(buf, starts, chunk.ends, ops, count, cid, scratch)
        if m < 0:
            raise RecordingError("a message record is too short")
        out[topic].append((m, scratch[:w].tobytes()))


class Truncated(Exception):
    """The file ends inside a record: it was cut off while being written."""


def top_records(fh, size: int):
    """(opcode, content) of each top-level record we use; others are skipped unread."""
    if fh.read(8) != MAGIC:
        raise RecordingError("not an MCAP file (no MCAP magic at the start)")
    pos = 8
    while pos < size:
        head = fh.read(9)
        if len(head) < 9:
            raise Truncated
        op, length = struct.unpack("<BQ", head)
        if pos + 9 + length > size:
            raise Truncated
        pos += 9 + length
        if op in (Opcode.CHUNK, Opcode.CHANNEL, Opcode.METADATA, Opcode.MESSAGE):
            yield op, fh.read(length)
        else:
            fh.seek(pos)
        if op in (Opcode.DATA_END, Opcode.FOOTER):
            return
    raise Truncated
