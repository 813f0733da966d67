"""The last two minutes of snapshots, as arrays for the plots, the live RMSE, the NIS sparkline
and the sensors' rates."""

from __future__ import annotations

import math
from collections import deque

from appliance.core.messages import Snapshot

STATES = ("theta1", "omega1", "theta2", "omega2")
#: the plots' windows (s), the first the default
WINDOWS_S = (30.0, 120.0, 10.0)
WINDOW_S = max(WINDOWS_S)
RMSE_S = 10.0
#: a channel's rate is its samples over the last this many seconds of sensor time
RATE_S = 2.0


def _num(v) -> float:
    return math.nan if v is None else float(v)


class History:
    """Per snapshot: sensor time (s), estimate, sigma and measurement per state, the NIS and
    the number of channels it is over, and each channel's count of samples."""

    def __init__(self, window_s: float = WINDOW_S):
        self.window_s = window_s
        self.rows: deque = deque()
        self.doubt: deque = deque()  # (t, nis, channels measured)
        self.seen: deque = deque()  # (t, {channel: samples with its value})
        self.last_seq = None
        self.added = 0  # rows added since the last clear: a row's place in the stream

    def add(self, snap: Snapshot) -> None:
        if snap.seq == self.last_seq or not snap.started:
            return
        self.last_seq = snap.seq
        t = snap.t_ns / 1e9
        if self.rows and t < self.rows[-1][0]:  # the appliance restarted, or a new recording
            self.rows.clear()
            self.doubt.clear()
            self.seen.clear()
            self.added = 0
        est, sig, meas = snap.state, snap.sigma, snap.measured_state
        self.rows.append((t, tuple(_num(est[s]) for s in STATES),
                          tuple(_num(sig[s]) for s in STATES),
                          tuple(_num(meas[s]) for s in STATES)))
        self.added += 1
        m = sum(1 for c, on in snap.sensors.items() if on and c not in snap.stale)
        self.doubt.append((t, _num(snap.nis), m))
        if snap.seen:
            self.seen.append((t, dict(snap.seen)))
        for q in (self.rows, self.doubt):
            while q and q[-1][0] - q[0][0] > self.window_s:
                q.popleft()
        while self.seen and self.seen[-1][0] - self.seen[0][0] > RATE_S:
            self.seen.popleft()

    def series(self, state: str, window_s: float | None = None) -> tuple[list, list, list,
                                                                         list]:
        """(t, estimate, sigma, measurement) of one state over the last window_s seconds."""
        i = STATES.index(state)
        t_end = self.rows[-1][0] if self.rows else 0.0
        w = self.window_s if window_s is None else window_s
        rows = [r for r in self.rows if t_end - r[0] <= w]
        return [r[0] for r in rows], [r[1][i] for r in rows], [r[2][i] for r in rows], \
            [r[3][i] for r in rows]

    def rmse(self, state: str, over_s: float = RMSE_S) -> float:
        """RMSE of the estimate against the measurement over the last ``over_s`` seconds
        (NaN without measurements): how good the virtual sensor is."""
        if not self.rows:
            return math.nan
        i = STATES.index(state)
        t_end = self.rows[-1][0]
        errs = [(r[1][i] - r[3][i]) ** 2 for r in self.rows
                if t_end - r[0] <= over_s and math.isfinite(r[1][i] - r[3][i])]
        return math.sqrt(sum(errs) / len(errs)) if errs else math.nan

    def nis(self, over_s: float) -> list[tuple[float, int]]:
        """(NIS, channels measured) per snapshot over the last ``over_s`` seconds."""
        if not self.doubt:
            return []
        t_end = self.doubt[-1][0]
        return [(v, m) for t, v, m in self.doubt if t_end - t <= over_s]

    def rate_hz(self, channel: str) -> float:
        """Samples a second that carried the channel's value, over the last RATE_S seconds
        of sensor time (NaN before two snapshots apart in time)."""
        if len(self.seen) < 2:
            return math.nan
        (t0, a), (t1, b) = self.seen[0], self.seen[-1]
        if t1 <= t0 or channel not in a or channel not in b:
            return math.nan
        return (b[channel] - a[channel]) / (t1 - t0)
