"""Estimates as a table (ESTIMATE_DTYPE): built from an observer run, written as CSV or MCAP."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from appliance.csv_splice import csv_body
from appliance.errors import RecordingError
from appliance.types import (
    DERIVED_NAMES,
    ESTIMATE_DTYPE,
    MEASUREMENT_CHANNELS,
    STATE_NAMES,
    STATE_UNITS,
)

ESTIMATE_TOPIC = "/estimate"


def estimate_table(t_ns: np.ndarray, run) -> np.ndarray:
    """ESTIMATE_DTYPE rows from an observer run (x, P or sigma, nis, flags, derived, innov)."""
    out = np.zeros(t_ns.shape[0], dtype=ESTIMATE_DTYPE)
    out["t_ns"] = t_ns
    sigma = run.sigma
    for i, s in enumerate(STATE_NAMES):
        out[s] = run.x[:, i]
        out[f"sigma_{s}"] = sigma[:, i]
    out["nis"], out["flags"] = run.nis, run.flags
    for i, d in enumerate(DERIVED_NAMES):
        out[d] = run.derived[:, i]
    for i, c in enumerate(MEASUREMENT_CHANNELS):
        out[f"innov_{c}"] = run.innovation[:, i]
    return out


def _unit(name: str) -> str:
    base = name.removeprefix("sigma_")
    if base in STATE_UNITS:
        return STATE_UNITS[base]
    for suffix, unit in (("_mps", "m/s"), ("_m", "m"), ("_n", "N")):
        if name.endswith(suffix):
            return unit
    if name.startswith("innov_"):
        return "m" if name[6] == "s" else "rad/s"
    return "-"


ESTIMATE_SCHEMA = {
    "title": "boomstate.Estimate",
    "description": "One estimation step: state, its standard deviations, NIS, flags (1 "
                   "Cholesky repaired, 2 diverged, 4 predict only), virtual-sensor outputs and "
                   "innovations (null when a channel was not used)",
    "type": "object",
    "properties": {
        n: ({"type": "integer", "description": "sensor timestamp [ns]" if n == "t_ns" else
             "bit flags"} if ESTIMATE_DTYPE[n].kind == "i"
            else {"type": ["number", "null"], "description": f"[{_unit(n)}]"})
        for n in ESTIMATE_DTYPE.names
    },
    "required": list(ESTIMATE_DTYPE.names),
}


def write_table_csv(path: str | Path, rows: np.ndarray) -> None:
    """A structured array of integer and float columns as CSV with a header (integer columns
    first); NaN as an empty cell; floats in their shortest exact form (orjson, spliced into
    lines by a numba kernel)."""
    names = rows.dtype.names
    ints = [n for n in names if rows.dtype[n].kind == "i"]
    floats = [n for n in names if rows.dtype[n].kind == "f"]
    if not ints or not floats or len(ints) + len(floats) != len(names):
        raise RecordingError("a CSV table needs integer and float columns only")
    body = b""
    if len(rows):
        body = csv_body(np.column_stack([rows[n] for n in ints]).astype(np.int64),
                        np.column_stack([rows[n] for n in floats]).astype(np.float64))
    try:
        with Path(path).open("wb") as fh:
            fh.write(",".join(ints + floats).encode() + b"\n")
            fh.write(body)
    except OSError as e:
        raise RecordingError(f"{path}: cannot write: {e.strerror}") from e
