"""Estimation over a recording's arrays: inputs, masks and time steps, then one observer run."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator

import numpy as np

from appliance.core.channels import MEASUREMENT_CHANNELS, PRESSURE_CHANNELS, STATE_NAMES
from appliance.core.errors import RecordingError
from observers.protocol import Observer, Run


def prepare(sensors: np.ndarray, sensor_mask: np.ndarray):
    """Arrays for a run from SENSOR_DTYPE rows: (u_hold, u_now, z, present, dt).

    Pressures are held over a sample where one is absent (input hold); a recording without any
    pressure reading in a channel is an error. dt comes from the sensor timestamps: a gap is
    predicted across in one step of its true length.
    """
    n = sensors.shape[0]
    if n == 0:
        raise RecordingError("the recording holds no samples")
    u = np.empty((n, 4))
    for i, c in enumerate(PRESSURE_CHANNELS):
        col = sensors[c]
        ok = np.isfinite(col)
        if not ok.any():
            raise RecordingError(f"the recording has no '{c}' pressure readings: the observer "
                                 "model needs all four chamber pressures as inputs")
        idx = np.where(ok, np.arange(n), 0)
        np.maximum.accumulate(idx, out=idx)
        first = int(np.argmax(ok))
        idx[:first] = first
        u[:, i] = col[idx]
    z = np.column_stack([sensors[c] for c in MEASUREMENT_CHANNELS]).astype(np.float64)
    present = np.isfinite(z) & sensor_mask[None, :]
    t = sensors["t_ns"]
    dt = np.empty(n)
    dt[0] = 0.0
    dt[1:] = np.diff(t) * 1e-9
    u_hold = np.empty_like(u)
    u_hold[0] = u[0]
    u_hold[1:] = u[:-1]
    return u_hold, u, np.ascontiguousarray(z), present, dt


#: steps per call where progress is shown (20 s of a 1 kHz recording)
PROGRESS_CHUNK = 20_000


def estimate(observer: Observer, sensors: np.ndarray, sensor_mask: np.ndarray,
             progress: Callable[[int], None] | None = None) -> Run:
    """Initialise from the first sample and run the whole recording (UKF or PF). With
    ``progress``, the run goes in chunks of PROGRESS_CHUNK steps and progress(steps done) is
    called after each: the same estimates bit for bit, as both observers keep their state
    (and the particle filter its random stream's position) between calls."""
    n = sensors.shape[0]
    if progress is None or n <= PROGRESS_CHUNK:
        run = next(estimate_parts(observer, sensors, sensor_mask, max(n, 1)))
        if progress is not None:
            progress(n)
        return run
    parts = []
    for part in estimate_parts(observer, sensors, sensor_mask, PROGRESS_CHUNK):
        parts.append(part)
        progress(min(len(parts) * PROGRESS_CHUNK, n))
    return concat_runs(parts)


def estimate_parts(observer: Observer, sensors: np.ndarray, sensor_mask: np.ndarray,
                   steps: int) -> Iterator[Run]:
    """:func:`estimate` as consecutive runs of ``steps`` steps (the last may be shorter),
    each handed on as soon as it is done (for a caller that writes one while the next is
    estimated); concatenated, the same bits as one whole run."""
    u_hold, u_now, z, present, dt = arrays = prepare(sensors, sensor_mask)
    observer.use_sensors(sensor_mask)
    observer.start(z[0], present[0], u_now[0])
    for k in range(0, z.shape[0], steps):
        yield observer.run(*(a[k:k + steps] for a in arrays))


def concat_runs(parts: list[Run]) -> Run:
    """One Run of consecutive runs' steps."""
    first = parts[0]
    return Run(**{f.name: (None if getattr(first, f.name) is None
                           else np.concatenate([getattr(r, f.name) for r in parts]))
                  for f in dataclasses.fields(Run)})


def rmse(run: Run, truth: np.ndarray) -> dict[str, float]:
    """Root-mean-square error of each state against the recording's truth."""
    return {s: float(np.sqrt(np.mean((run.x[:, i] - truth[s]) ** 2)))
            for i, s in enumerate(STATE_NAMES)}
