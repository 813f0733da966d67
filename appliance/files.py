"""Open and save recordings by file name: ``.mcap`` or ``.csv``."""

from __future__ import annotations

from pathlib import Path

from appliance.csvfile import read_csv, write_csv
from appliance.errors import RecordingError
from appliance.live_recording import as_recording, is_live_recording, read_live_recording
from appliance.recording import Recording, read_recording, write_recording


def _kind(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in (".mcap", ".csv"):
        raise RecordingError(f"{path}: unknown recording type '{suffix}' (use .mcap or .csv)")
    return suffix


def load(path: str | Path) -> Recording:
    """Read a recording, MCAP or CSV by its extension (an appliance recording: its decoded
    samples)."""
    path = Path(path)
    if _kind(path) == ".csv":
        return read_csv(path)
    if is_live_recording(path):
        rec = as_recording(read_live_recording(path))
        if rec.sensors.shape[0] == 0:
            raise RecordingError(f"{path}: the appliance recorded no samples"
                                 + (" (the file is cut off)" if rec.truncated else ""))
        return rec
    return read_recording(path)


def save(path: str | Path, rec: Recording) -> None:
    """Write a recording, MCAP or CSV by its extension."""
    path = Path(path)
    if _kind(path) == ".csv":
        write_csv(path, rec)
    else:
        write_recording(path, rec)
