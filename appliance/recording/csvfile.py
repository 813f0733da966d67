"""CSV import and export of recordings: the columns a test rig logs.

Columns: ``t_ns, seq, s1, s2, gyro1, gyro2, p1a, p1b, p2a, p2b`` (SI units; the header row names
them, in any order, extra columns ignored), then optionally the truth columns prefixed
``true_`` (``true_theta1`` ...). An empty measurement cell means the channel was absent in that
sample; the text ``nan``, a non-numeric cell, or a time that does not increase is an error that
names the row and column.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from appliance.core.channels import SENSOR_DTYPE, TRUTH_DTYPE
from appliance.core.errors import RecordingError
from appliance.recording.json_mcap import Recording

SENSOR_COLUMNS = SENSOR_DTYPE.names
TRUTH_COLUMNS = tuple(f"true_{n}" for n in TRUTH_DTYPE.names if n != "t_ns")
INTEGER_COLUMNS = ("t_ns", "seq")


def _cell(x) -> str:
    if isinstance(x, float):
        return "" if math.isnan(x) else repr(x)
    return str(x)


def write_csv(path: str | Path, rec: Recording) -> None:
    """Write the sensors (and the truth, when present) as one CSV file with a header row."""
    cols = [rec.sensors[n].tolist() for n in SENSOR_COLUMNS]
    header = list(SENSOR_COLUMNS)
    if rec.truth is not None:
        cols += [rec.truth[n[5:]].tolist() for n in TRUTH_COLUMNS]
        header += TRUTH_COLUMNS
    try:
        with Path(path).open("w", newline="") as fh:
            fh.write(",".join(header) + "\n")
            fh.writelines(",".join(map(_cell, row)) + "\n" for row in zip(*cols, strict=True))
    except OSError as e:
        raise RecordingError(f"{path}: cannot write: {e.strerror}") from e


def read_csv(path: str | Path) -> Recording:
    """Read a CSV recording; errors name the file, the row (1 = header) and the column."""
    origin = str(path)
    try:
        with Path(path).open(newline="") as fh:
            rows = list(csv.reader(fh))
    except OSError as e:
        raise RecordingError(f"{origin}: cannot read: {e.strerror}") from e
    except (UnicodeDecodeError, csv.Error) as e:
        raise RecordingError(f"{origin}: not a CSV text file: {e}") from e
    if not rows:
        raise RecordingError(f"{origin}: empty file (no header row)")
    header = [h.strip() for h in rows[0]]
    missing = [c for c in SENSOR_COLUMNS if c not in header]
    if missing:
        raise RecordingError(f"{origin}: missing column(s) {', '.join(missing)} in the header")
    body = rows[1:]
    if not body:
        raise RecordingError(f"{origin}: no data rows")
    has_truth = all(c in header for c in TRUTH_COLUMNS)
    wanted = list(SENSOR_COLUMNS) + (list(TRUTH_COLUMNS) if has_truth else [])
    index = {c: header.index(c) for c in wanted}
    data = {c: np.empty(len(body), dtype=np.int64 if c in INTEGER_COLUMNS else np.float64)
            for c in wanted}
    for r, row in enumerate(body, start=2):
        if len(row) < len(header):
            raise RecordingError(f"{origin}: row {r} has {len(row)} cells, the header has "
                                 f"{len(header)}")
        for c in wanted:
            data[c][r - 2] = _parse(row[index[c]], r, c, origin)
    sensors = np.zeros(len(body), dtype=SENSOR_DTYPE)
    for c in SENSOR_COLUMNS:
        sensors[c] = data[c]
    steps = np.diff(sensors["t_ns"])
    bad = np.flatnonzero(steps <= 0)
    if bad.size:
        r = bad[0] + 3
        raise RecordingError(f"{origin}: row {r} column 't_ns': time does not increase "
                             f"({sensors['t_ns'][bad[0]]} then {sensors['t_ns'][bad[0] + 1]})")
    truth = None
    if has_truth:
        truth = np.zeros(len(body), dtype=TRUTH_DTYPE)
        truth["t_ns"] = sensors["t_ns"]
        for c in TRUTH_COLUMNS:
            col = data[c]
            if np.isnan(col).any():
                r = int(np.flatnonzero(np.isnan(col))[0]) + 2
                raise RecordingError(f"{origin}: row {r} column '{c}': empty truth cell")
            truth[c[5:]] = col
    return Recording(sensors=sensors, truth=truth, metadata={})


def _parse(text: str, row: int, column: str, origin: str) -> float | int:
    text = text.strip()
    if column in INTEGER_COLUMNS:
        try:
            v = int(text)
        except ValueError:
            v = None
        if v is None or not -(2**63) <= v < 2**63:
            raise RecordingError(f"{origin}: row {row} column '{column}': needs a 64-bit "
                                 f"integer, got {text!r}")
        return v
    if text == "":
        return math.nan
    try:
        x = float(text)
    except ValueError:
        raise RecordingError(f"{origin}: row {row} column '{column}': not a number: "
                             f"{text!r}") from None
    if not math.isfinite(x):
        raise RecordingError(f"{origin}: row {row} column '{column}': {text!r} is not a finite "
                             "number (leave the cell empty for an absent channel)")
    return x
