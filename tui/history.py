"""The last half minute of snapshots, as arrays for the plots and the live RMSE."""

from __future__ import annotations

import math
from collections import deque

from appliance.core.messages import Snapshot

STATES = ("theta1", "omega1", "theta2", "omega2")
WINDOW_S = 30.0
RMSE_S = 10.0


def _num(v) -> float:
    return math.nan if v is None else float(v)


class History:
    """(sensor time s, estimate, sigma, measurement) per state, appended per snapshot."""

    def __init__(self, window_s: float = WINDOW_S):
        self.window_s = window_s
        self.rows: deque = deque()
        self.last_seq = None

    def add(self, snap: Snapshot) -> None:
        if snap.seq == self.last_seq or not snap.started:
            return
        self.last_seq = snap.seq
        t = snap.t_ns / 1e9
        if self.rows and t < self.rows[-1][0]:
            self.rows.clear()  # the appliance restarted, or a new recording
        est, sig, meas = snap.state, snap.sigma, snap.measured_state
        self.rows.append((t, tuple(_num(est[s]) for s in STATES),
                          tuple(_num(sig[s]) for s in STATES),
                          tuple(_num(meas[s]) for s in STATES)))
        while self.rows and self.rows[-1][0] - self.rows[0][0] > self.window_s:
            self.rows.popleft()

    def series(self, state: str) -> tuple[list, list, list, list]:
        i = STATES.index(state)
        t = [r[0] for r in self.rows]
        return t, [r[1][i] for r in self.rows], [r[2][i] for r in self.rows], \
            [r[3][i] for r in self.rows]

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
