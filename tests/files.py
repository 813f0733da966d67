"""Helpers for tests that need a changed copy of a shipped file, or a hostile one."""

from pathlib import Path


def edited_copy(shipped: Path, tmp_path: Path, old: str, new: str) -> Path:
    """A copy of ``shipped`` in tmp_path with ``old`` replaced by ``new`` (which must occur)."""
    text = shipped.read_text()
    assert old in text, f"{old!r} is not in {shipped.name}"
    f = tmp_path / shipped.name
    f.write_text(text.replace(old, new))
    return f


def claim_huge_chunks(path: Path, usize: int = 1 << 40) -> int:
    """Rewrite every chunk record of an MCAP file to claim ``usize`` bytes uncompressed (a
    hostile file: a reader that believes it allocates that much); returns how many."""
    raw = bytearray(path.read_bytes())
    pos, n = 8, 0
    while pos + 9 <= len(raw):
        op, length = raw[pos], int.from_bytes(raw[pos + 1:pos + 9], "little")
        if op == 0x06:  # a chunk: start, end, then the uncompressed size
            raw[pos + 9 + 16:pos + 9 + 24] = usize.to_bytes(8, "little")
            n += 1
        pos += 9 + length
    path.write_bytes(bytes(raw))
    return n
