"""Estimates as a table (ESTIMATE_DTYPE): built from an observer run, written as CSV or MCAP."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from appliance.core.channels import (
    DERIVED_NAMES,
    ESTIMATE_DTYPE,
    MEASUREMENT_CHANNELS,
    STATE_NAMES,
    STATE_UNITS,
)
from appliance.core.errors import RecordingError
from appliance.recording.csv_splice import write_lines
from observers.augment import NAMES as AUG_NAMES
from observers.augment import UNITS as AUG_UNITS

ESTIMATE_TOPIC = "/estimate"


def unknown_columns(run) -> list[tuple[str, np.ndarray]]:
    """The augmented unknowns the run estimated, each as its column and its sigma's
    ("payload_kg", "sigma_payload_kg", ...), after the columns of ESTIMATE_DTYPE."""
    out = []
    for name in AUG_NAMES:
        got = run.unknown(name)
        if got is not None:
            out += [(name, got[0]), (f"sigma_{name}", got[1])]
    return out


def estimate_table(t_ns: np.ndarray, run) -> np.ndarray:
    """ESTIMATE_DTYPE rows from an observer run (x, P or sigma, nis, flags, derived, innov),
    and the augmented unknowns' columns where the observer estimated them."""
    extra = unknown_columns(run)
    dtype = np.dtype(ESTIMATE_DTYPE.descr + [(n, np.float64) for n, _ in extra])
    out = np.zeros(t_ns.shape[0], dtype=dtype)
    for n, v in extra:
        out[n] = v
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
                   "Cholesky repaired, 2 diverged, 4 predict only, 32 model mismatch; the "
                   "particle filter's 8 resampled, 16 recovered), "
                   "virtual-sensor outputs and innovations (null when a channel was not used); "
                   "the augmented unknowns (payload, lumped cylinder forces, gyro biases) and "
                   "their sigmas where the observer estimated them",
    "type": "object",
    "properties": {
        **{n: ({"type": "integer", "description": "sensor timestamp [ns]" if n == "t_ns" else
                "bit flags"} if ESTIMATE_DTYPE[n].kind == "i"
               else {"type": ["number", "null"], "description": f"[{_unit(n)}]"})
           for n in ESTIMATE_DTYPE.names},
        **{f"{pre}{n}": {"type": ["number", "null"], "description": f"[{u}]"}
           for n, u in zip(AUG_NAMES, AUG_UNITS, strict=True) for pre in ("", "sigma_")},
    },
    "required": list(ESTIMATE_DTYPE.names),
}


def write_table_csv(path: str | Path, rows: np.ndarray) -> None:
    """A structured array of integer and float columns as CSV with a header (integer columns
    first); NaN as an empty cell; floats in their shortest exact form."""
    names = rows.dtype.names
    ints = [n for n in names if rows.dtype[n].kind == "i"]
    floats = [n for n in names if rows.dtype[n].kind == "f"]
    if not ints or not floats or len(ints) + len(floats) != len(names):
        raise RecordingError("a CSV table needs integer and float columns only")
    write_blocks_csv(path, ints, np.column_stack([rows[n] for n in ints]),
                      floats, np.column_stack([rows[n] for n in floats]))


#: the float columns of ESTIMATE_DTYPE in the order of an observer run's arrays
_RUN_FLOATS = [n for n in ESTIMATE_DTYPE.names if ESTIMATE_DTYPE[n].kind == "f"]


def write_run_csv(path: str | Path, t_ns: np.ndarray, run) -> None:
    """An observer run as the estimate CSV (the columns of ESTIMATE_DTYPE, integers first),
    straight from the run's arrays: the same file as write_table_csv(estimate_table(...))."""
    with RunCsvWriter(path) as w:
        w.write(t_ns, run)


class RunCsvWriter:
    """The estimate CSV of consecutive runs (observers.estimate.estimate_parts), one part at
    a time: the header from the first part's columns, then each part's lines; the same file
    as write_run_csv of the whole run. A context manager; OSError as RecordingError, naming
    ``shown`` (default: path; the file a user asked for where path is its part file)."""

    def __init__(self, path: str | Path, shown: str | Path | None = None):
        self.path = Path(path)
        self._fh = None
        try:
            self._fh = self.path.open("wb")
        except OSError as e:
            raise RecordingError(f"{shown or path}: cannot write: {e.strerror}") from e
        self.path = Path(shown or path)
        self._names: list[str] | None = None

    def write(self, t_ns: np.ndarray, run) -> None:
        extra = unknown_columns(run)
        names = _RUN_FLOATS + [n for n, _ in extra]
        floats = np.hstack([run.x, run.sigma, run.nis[:, None], run.derived, run.innovation]
                           + [v[:, None] for _, v in extra])
        ints = np.column_stack([t_ns, run.flags]).astype(np.int64)
        try:
            if self._names is None:
                self._names = names
                self._fh.write(",".join(["t_ns", "flags"] + names).encode() + b"\n")
            elif names != self._names:
                raise RecordingError(f"{self.path}: a part of the run has other columns")
            write_lines(self._fh, ints, np.ascontiguousarray(floats, dtype=np.float64))
        except OSError as e:
            raise RecordingError(f"{self.path}: cannot write: {e.strerror}") from e

    def close(self) -> None:
        if self._fh is not None:
            fh, self._fh = self._fh, None
            try:
                fh.close()
            except OSError as e:
                raise RecordingError(f"{self.path}: cannot write: {e.strerror}") from e

    def __enter__(self) -> RunCsvWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def write_blocks_csv(path, int_names, int_block, float_names, float_block) -> None:
    """Two 2-D blocks with the same row count as CSV lines under one header row (orjson
    prints the numbers, a numba kernel splices the lines: appliance.recording.csv_splice)."""
    int_block = np.ascontiguousarray(int_block, dtype=np.int64)
    float_block = np.ascontiguousarray(float_block, dtype=np.float64)
    try:
        with Path(path).open("wb") as fh:
            fh.write(",".join(list(int_names) + list(float_names)).encode() + b"\n")
            write_lines(fh, int_block, float_block)
    except OSError as e:
        raise RecordingError(f"{path}: cannot write: {e.strerror}") from e
