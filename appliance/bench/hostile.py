"""Hostile copies of a recording, for ``boomstate bench --faults`` and the tests: files whose
chunks lie about their size, a decompression bomb, a cut-off file, flipped bytes, garbage
after the magic. A reader must refuse or read each as far as it is whole, with an error that
names the file, in bounded memory."""

from __future__ import annotations

import struct
from pathlib import Path

import zstandard

MAGIC = b"\x89MCAP0\r\n"
OP_CHUNK = 0x06


def claim_huge_chunks(path: Path, usize: int = 1 << 40) -> int:
    """Rewrite every chunk record of an MCAP file to claim ``usize`` bytes uncompressed (a
    reader that believes it allocates that much); returns how many."""
    raw = bytearray(path.read_bytes())
    pos, n = len(MAGIC), 0
    while pos + 9 <= len(raw):
        op, length = raw[pos], int.from_bytes(raw[pos + 1:pos + 9], "little")
        if op == OP_CHUNK:  # a chunk: start, end, then the uncompressed size
            raw[pos + 9 + 16:pos + 9 + 24] = usize.to_bytes(8, "little")
            n += 1
        pos += 9 + length
    path.write_bytes(bytes(raw))
    return n


def bomb_chunk(size: int = 1 << 30) -> bytes:
    """A chunk record whose zstd data inflates to ``size`` zero bytes while it claims 4 KB
    (and a CRC of 0, which the format lets mean "not given")."""
    cctx = zstandard.ZstdCompressor(level=3)
    out = cctx.compressobj()
    block = bytes(1 << 20)
    data = b"".join(out.compress(block) for _ in range(size >> 20)) + out.flush()
    comp = b"zstd"
    body = (struct.pack("<QQQI", 0, 1, 4096, 0) + struct.pack("<I", len(comp)) + comp
            + struct.pack("<Q", len(data)) + data)
    return bytes([OP_CHUNK]) + struct.pack("<Q", len(body)) + body


def hostile_copies(src: Path, out: Path) -> list[Path]:
    """The hostile variants of ``src`` in ``out``."""
    raw = src.read_bytes()
    files = {}
    files["huge-chunk-claims.mcap"] = raw
    files["cut-off.mcap"] = raw[:len(raw) * 3 // 5]
    flipped = bytearray(raw)  # 16 bytes at each tenth: chunks' data, and some index
    for tenth in range(1, 10):
        for k in range(len(raw) * tenth // 10, len(raw) * tenth // 10 + 16):
            flipped[k] ^= 0x5A
    files["flipped-bytes.mcap"] = bytes(flipped)
    files["garbage.mcap"] = MAGIC + bytes((i * 7919) % 251 for i in range(200_000))
    after_header = len(MAGIC) + 9 + int.from_bytes(raw[len(MAGIC) + 1:len(MAGIC) + 9], "little")
    files["zstd-bomb.mcap"] = raw[:after_header] + bomb_chunk() + raw[after_header:]
    files["empty.mcap"] = b""
    paths = []
    for name, data in files.items():
        p = out / name
        p.write_bytes(data)
        paths.append(p)
    claim_huge_chunks(out / "huge-chunk-claims.mcap")
    return paths
