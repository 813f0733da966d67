"""Column blocks: preallocated rows that the loop fills and hands on (to the recorder) when full,
and their compact encoding for recordings.

A full block is passed on as a dict of column copies, so the loop goes on writing into the
same arrays. Encoded, every column is stored as little-endian bytes in a msgpack map, column-
major (a channel's values lie together), integer columns as differences from the previous row
(time stamps and sequence numbers then compress to almost nothing), and every column byte-
shuffled (byte 0 of all values, then byte 1, ...), so zstd finds the slowly changing high bytes.

Estimates are stored with the state in float32 (1e-7 relative: far below any sigma), sigma
and NIS to 12 mantissa bits, beside a CRC-32 of the full-precision float64 state and
covariance of every step of the block, so a replay can prove it reproduced the live filter
bit for bit without storing 128 bytes a step.
"""

from __future__ import annotations

import zlib
from typing import NamedTuple

import msgpack
import numpy as np

from appliance.core.ring import NCH

#: name: (shape, dtype in memory, dtype stored, delta-coded)
SAMPLE_COLUMNS = {"recv_ns": ((), np.int64, np.int64, True),
                  "t_ns": ((), np.int64, np.int64, True),
                  "seq": ((), np.int64, np.int64, True),
                  "values": ((NCH,), np.float64, np.float64, False)}
#: latency_us: receipt to estimate; compute_us10: the step's own time in 0.1 us (both stored
#: as uint16, saturating: 65 ms and 6.5 ms); mask: bit i set when measurement channel i was
#: used; P is not stored, only in the CRC
ESTIMATE_COLUMNS = {"t_ns": ((), np.int64, np.int64, True),
                    "seq": ((), np.int64, np.int64, True),
                    "latency_us": ((), np.int64, np.uint16, False),
                    "compute_us10": ((), np.int64, np.uint16, False),
                    "x": ((4,), np.float64, np.float32, False),
                    "sigma": ((4,), np.float64, np.float32, False),
                    "nis": ((), np.float64, np.float32, False),
                    "flags": ((), np.int64, np.uint8, False),
                    "mask": ((), np.int64, np.uint8, False),
                    "P": ((4, 4), np.float64, None, False),
                    # payload (estimate kg, variance kg^2): format 2 stores it, format 1 not
                    "payload": ((2,), np.float64, None, False)}
FORMAT = 1
PAD_WIDTH = 16  # raw frames up to this long are stored as a padded table (CAN: 8)
#: float32 columns kept to this many mantissa bits (1/4096 relative: ample for a standard
#: deviation or an NIS, and the dropped bits are noise that zstd cannot compress)
MANTISSA_BITS = {"sigma": 12, "nis": 12}


class Block:
    """``rows`` preallocated rows of named columns; ``full`` after ``rows`` appends."""

    def __init__(self, columns: dict, rows: int):
        self.rows = rows
        self.columns = columns
        self.cols = {k: np.zeros((rows, *spec[0]), spec[1]) for k, spec in columns.items()}
        self.n = 0

    @property
    def full(self) -> bool:
        return self.n >= self.rows

    def extend(self, columns: dict, n: int, emit) -> None:
        """Append n rows (each column an array of n rows, or one value for all of them),
        handing every block that fills to ``emit`` (its rows taken, as ``take`` gives them)."""
        a = 0
        while a < n:
            j = self.n
            b = min(n, a + self.rows - j)
            for k, v in columns.items():
                self.cols[k][j:j + b - a] = v[a:b] if isinstance(v, np.ndarray) else v
            self.n += b - a
            if self.full:
                emit(self.take())
            a = b

    def take(self) -> dict[str, np.ndarray]:
        """The filled rows as copies; the block starts over."""
        out = {k: v[:self.n].copy() for k, v in self.cols.items()}
        self.n = 0
        return out


def state_crc(x: np.ndarray, P: np.ndarray) -> int:  # noqa: N803
    """CRC-32 of the float64 bytes of every step's state and covariance, in order."""
    return zlib.crc32(np.ascontiguousarray(P).tobytes(), zlib.crc32(
        np.ascontiguousarray(x).tobytes()))


def round_mantissa(a: np.ndarray, bits: int) -> np.ndarray:
    """float32 rounded to nearest with ``bits`` mantissa bits (non-finite values unchanged)."""
    u = a.view(np.uint32).copy()
    drop = 23 - bits
    r = (u + np.uint32(1 << (drop - 1))) & np.uint32(~((1 << drop) - 1) & 0xFFFFFFFF)
    return np.where(np.isfinite(a), r, u).view(np.float32)


def _shuffle(a: np.ndarray) -> bytes:
    a = np.ascontiguousarray(a)
    return a.view(np.uint8).reshape(-1, a.dtype.itemsize).T.tobytes()


def _unshuffle(b: bytes, dtype) -> np.ndarray:
    size = np.dtype(dtype).itemsize
    u = np.frombuffer(b, np.uint8).reshape(size, -1).T.copy()
    return u.view(dtype).reshape(-1)


def encode_block(cols: dict[str, np.ndarray], columns: dict) -> bytes:
    """One block as a msgpack map (see the module docstring)."""
    n = len(next(iter(cols.values())))
    m: dict = {"format": FORMAT, "rows": n}
    for name, (_shape, _, stored, delta) in columns.items():
        if stored is None:
            continue
        a = cols[name]
        if delta:
            a = np.diff(a, prepend=0)
        elif stored == np.uint16:
            a = np.clip(a, 0, 65535)
        elif name in MANTISSA_BITS:
            a = round_mantissa(a.astype(np.float32), MANTISSA_BITS[name])
        m[name] = _shuffle(a.T.astype(stored))  # column-major: .T before flattening
    if "P" in columns:
        m["crc"] = state_crc(cols["x"], cols["P"])
    return msgpack.packb(m)


def decode_block(data: bytes, columns: dict) -> dict[str, np.ndarray]:
    """The inverse of encode_block (stored precision); raises ValueError on a bad block."""
    m = msgpack.unpackb(data)
    if not isinstance(m, dict) or m.get("format") != FORMAT:
        raise ValueError("not a boomstate column block")
    n = m["rows"]
    out = {}
    for name, (shape, dtype, stored, delta) in columns.items():
        if stored is None:
            continue
        flat = _unshuffle(m[name], stored)
        if flat.size != n * int(np.prod(shape or (1,))):
            raise ValueError(f"column {name} has {flat.size} values for {n} rows")
        a = flat.reshape(*shape[::-1], n).T if shape else flat
        a = a.astype(dtype)
        out[name] = np.cumsum(a, axis=0) if delta else a
    if "crc" in m:
        out["crc"] = m["crc"]
    return out


def encode_raw(recv_ns: list[int], frames: list[bytes], ids: list[int] | None = None,
               peers: list[str] | None = None) -> bytes:
    """A batch of raw frames: receive times (delta-coded), lengths, and the bytes: short
    frames (CAN) as a zero-padded table stored byte position by byte position (a signal's
    bytes then lie together), longer ones (datagrams) back to back; for CAN also the ids, for
    datagrams the senders' addresses."""
    lens = np.array([len(f) for f in frames], np.uint16)
    m = {"format": FORMAT, "rows": len(frames),
         "recv_ns": _shuffle(np.diff(np.array(recv_ns, np.int64), prepend=0)),
         "len": _shuffle(lens)}
    width = int(lens.max()) if len(frames) else 0
    if 0 < width <= PAD_WIDTH:
        table = np.zeros((len(frames), width), np.uint8)
        for j, f in enumerate(frames):
            table[j, :len(f)] = np.frombuffer(f, np.uint8)
        m["table"] = table.T.tobytes()
    else:
        m["data"] = b"".join(frames)
    if ids is not None:
        m["id"] = _shuffle(np.array(ids, np.uint32))
    if peers is not None:
        m["peer"] = peers
    return msgpack.packb(m)


class RawBatch(NamedTuple):
    recv_ns: np.ndarray
    frames: list[bytes]
    ids: np.ndarray | None  # CAN arbitration ids
    peers: list[str] | None  # datagram senders


def decode_raw(data: bytes) -> RawBatch:
    """A raw batch back; raises ValueError."""
    m = msgpack.unpackb(data)
    if not isinstance(m, dict) or m.get("format") != FORMAT:
        raise ValueError("not a boomstate raw batch")
    recv = np.cumsum(_unshuffle(m["recv_ns"], np.int64))
    lens = _unshuffle(m["len"], np.uint16).tolist()
    if len(recv) != len(lens):
        raise ValueError("a raw batch has as many lengths as receive times")
    if "table" in m:
        width = max(lens) if lens else 0
        if len(m["table"]) != width * len(lens):
            raise ValueError("a raw batch's table does not match its lengths")
        table = np.frombuffer(m["table"], np.uint8).reshape(width, -1).T
        frames = [table[j, :n].tobytes() for j, n in enumerate(lens)]
    else:
        d = m["data"]
        ends = np.cumsum(np.array(lens, np.int64)).tolist()
        if (ends[-1] if ends else 0) != len(d):
            raise ValueError("a raw batch's lengths do not match its bytes")
        frames = [d[e - n:e] for e, n in zip(ends, lens, strict=True)]
    ids = _unshuffle(m["id"], np.uint32) if "id" in m else None
    peers = m.get("peer")
    if peers is not None and len(peers) != len(frames):
        raise ValueError("a raw batch has as many senders as frames")
    return RawBatch(recv, frames, ids, peers)
