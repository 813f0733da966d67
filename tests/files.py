"""Helpers for tests that need a changed copy of a shipped file, or a hostile one."""

from pathlib import Path

from appliance.bench.hostile import claim_huge_chunks  # noqa: F401 (the tests' name for it)


def edited_copy(shipped: Path, tmp_path: Path, old: str, new: str) -> Path:
    """A copy of ``shipped`` in tmp_path with ``old`` replaced by ``new`` (which must occur)."""
    text = shipped.read_text()
    assert old in text, f"{old!r} is not in {shipped.name}"
    f = tmp_path / shipped.name
    f.write_text(text.replace(old, new))
    return f
