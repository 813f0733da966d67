"""Open and save recordings by file name: ``.mcap`` or ``.csv``."""

from __future__ import annotations

from pathlib import Path

from appliance.core.errors import RecordingError
from appliance.recording.block_mcap import as_recording, is_live_recording, read_live_recording
from appliance.recording.csvfile import read_csv, write_csv
from appliance.recording.json_mcap import Recording, read_recording, write_recording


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


def warm_up() -> None:
    """Load the recording reader's and the CSV writer's kernels, so that no timed read or
    write, and no first recording of a running appliance, pays for their start-up."""
    from appliance.recording import csv_splice, json_rows, mcap_scan

    for module in (mcap_scan, json_rows, csv_splice):
        module.warm()
