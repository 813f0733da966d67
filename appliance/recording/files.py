"""Open and save recordings by file name: ``.mcap`` or ``.csv``.

``open_recording`` is the one way in for every reader of a file (``estimate``, ``replay``,
``info``, ``convert``, the fleet, the benchmarks). MCAP files are read by mcap's own reader with
a decoder per message encoding (appliance.recording.mcap_read: protobuf and msgpack for the
appliance's files, JSON for the twin's). The twin's files in this writer's exact form have a
fast decoder besides (appliance.recording.json_mcap.read_fast: records split by hand, JSON by a
numba kernel), since mcap's reader alone takes longer than the whole ``estimate`` budget for
the 40 s reference (``boomstate bench`` times both); it gives the same arrays, and any file it
does not recognise goes to mcap's reader.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from appliance.core.channels import CHANNELS
from appliance.core.errors import RecordingError
from appliance.recording.csvfile import read_csv, write_csv
from appliance.recording.json_mcap import SENSORS_TOPIC, Recording, read_fast, write_recording
from appliance.recording.mcap_read import (
    LiveRecording,
    as_recording,
    is_live_recording,
    read_mcap,
)
from appliance.recording.recorder import PROFILE as APPLIANCE_PROFILE

DECODERS = ("auto", "fast", "mcap")


@dataclass
class RecordingFile:
    """An opened recording. ``decoder``: "fast", "mcap" (mcap's reader) or "csv"; ``content``:
    every topic as mcap's reader decoded it (None from the fast decoder and CSV)."""

    path: Path
    decoder: str
    content: LiveRecording | None = None
    rec: Recording | None = None

    @property
    def appliance(self) -> bool:
        """Written by the live appliance: samples as received, their frames, its estimates."""
        return self.content is not None and self.content.profile == APPLIANCE_PROFILE

    @property
    def truncated(self) -> bool:
        return self.rec.truncated if self.rec is not None else self.content.truncated

    def samples(self) -> Recording:
        """One row per sample (sequence number, in order), the twin's truth where the file
        has it, the metadata."""
        if self.rec is not None:
            return self.rec
        c = self.content
        if c.sensor_rows is not None:
            return Recording(sensors=c.sensor_rows, truth=c.truth, metadata=c.metadata,
                             truncated=c.truncated)
        if not self.appliance:
            raise RecordingError(f"{self.path}: no {SENSORS_TOPIC} messages"
                                 + (" (the file is cut off before its first chunk)"
                                    if c.truncated else ""))
        rec = as_recording(c)
        if rec.sensors.shape[0] == 0:
            raise RecordingError(f"{self.path}: the appliance recorded no samples"
                                 + (" (the file is cut off)" if rec.truncated else ""))
        return rec

    def as_received(self) -> LiveRecording:
        """What replay feeds the loop: the appliance's own file as it is; a recording of
        samples as the appliance would have received them, one per sample period (there are
        no frames to decode)."""
        if self.appliance:
            return self.content
        r = self.samples()
        s = r.sensors
        samples = {"recv_ns": s["t_ns"] + 1_000_000_000, "t_ns": s["t_ns"], "seq": s["seq"],
                   "values": np.column_stack([s[c] for c in CHANNELS])}
        return LiveRecording(samples, {}, [], [], [], [], [], metadata=r.metadata,
                             truncated=r.truncated)


def _kind(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in (".mcap", ".csv"):
        raise RecordingError(f"{path}: unknown recording type '{suffix}' (use .mcap or .csv)")
    return suffix


def open_recording(path: str | Path, decoder: str = "auto") -> RecordingFile:
    """Open a recording, MCAP or CSV by its extension. decoder: "auto" (the fast one where the
    file is in its form, else mcap's reader), "fast" (an error where the file is not in its
    form), "mcap" (mcap's reader only)."""
    path = Path(path)
    if decoder not in DECODERS:
        raise ValueError(f"decoder {decoder!r}: use one of {', '.join(DECODERS)}")
    if _kind(path) == ".csv":
        return RecordingFile(path, "csv", rec=read_csv(path))
    if decoder != "mcap" and not is_live_recording(path):
        rec = read_fast(path)
        if rec is not None:
            return RecordingFile(path, "fast", rec=rec)
        if decoder == "fast":
            raise RecordingError(f"{path}: not in the form of the fast decoder (boomstate's "
                                 "own simulated recordings); open it with decoder 'auto'")
    return RecordingFile(path, "mcap", content=read_mcap(path))


def load(path: str | Path) -> Recording:
    """A recording's samples (``open_recording(path).samples()``)."""
    return open_recording(path).samples()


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
