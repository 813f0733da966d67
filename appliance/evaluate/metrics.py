"""What one observer run says against the truth: RMSE per state, NEES coverage (the share of
steps whose normalised estimation error lies inside the two-sided 95% chi-square band of the
state's dimension: about 0.95 for an honest sigma) and where the steps outside it lie (the
start, after a payload change, the rest), NIS per measured channel (about 1), the time to
settle after each payload step, divergences; and the payload, where the observer estimates
it: its RMSE, its error PAYLOAD_AFTER_S after each change (and after the start), and the share
of steps its sigma covers (|error| <= 1.96 sigma: about 0.95 for an honest sigma).

The chi-square quantiles: appliance.core.chi2 (no scipy on the appliance).
"""

from __future__ import annotations

import math

import numpy as np

from appliance.core.channels import STATE_NAMES
from appliance.core.chi2 import chi2_ppf

#: the two-sided band a consistent filter's NEES falls in 95% of the time
NEES_BAND = 0.95
#: a state is settled when its error stays within max(2 x its RMS over the 2 s before the
#: step, these floors) for SETTLE_HOLD_S (rad, rad/s, rad, rad/s)
SETTLE_FLOOR = (1e-3, 4e-3, 1e-3, 4e-3)
SETTLE_BEFORE_S = 2.0
SETTLE_HOLD_S = 1.0
#: the payload is judged from this long after each change (and after the start) to the next
PAYLOAD_AFTER_S = 3.0
#: |error| / sigma inside this is a covered step (the two-sided 95% band of one normal)
Z95 = 1.959964


def nees(x: np.ndarray, P: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """e^T P^-1 e per step, e = x - truth; NaN where P is not positive definite."""
    e = x - truth
    out = np.full(len(e), np.nan)
    ok = np.all(np.isfinite(P), axis=(1, 2)) & np.all(np.isfinite(e), axis=1)
    if ok.any():
        try:
            L = np.linalg.cholesky(P[ok])
        except np.linalg.LinAlgError:  # one at a time: keep the good ones
            for k in np.flatnonzero(ok):
                try:
                    y = np.linalg.solve(np.linalg.cholesky(P[k]), e[k])
                    out[k] = float(y @ y)
                except np.linalg.LinAlgError:
                    pass
            return out
        y = np.linalg.solve(L, e[ok][..., None])[..., 0]
        out[ok] = np.einsum("ki,ki->k", y, y)
    return out


def coverage(values: np.ndarray, dof: int, band: float = NEES_BAND) -> float:
    """The share of steps inside the two-sided ``band`` of chi-square(dof) (NaN counts out)."""
    return tails(values, dof, band)[1]


def _outside(values: np.ndarray, dof: int, band: float) -> tuple[np.ndarray, np.ndarray]:
    """Per step: below the two-sided ``band`` of chi-square(dof), and above it (NaN counts
    above: no usable covariance)."""
    lo, hi = chi2_ppf((1 - band) / 2, dof), chi2_ppf((1 + band) / 2, dof)
    below = values < lo
    return below, ~(below | ((values >= lo) & (values <= hi)))


def tails(values: np.ndarray, dof: int, band: float = NEES_BAND) -> tuple[float, float, float]:
    """The shares of steps below, inside and above the two-sided ``band`` of chi-square(dof):
    below means a sigma too cautious for its errors, above one too confident (NaN counts
    above: no usable covariance)."""
    if not len(values):
        return math.nan, math.nan, math.nan
    below, above = _outside(values, dof, band)
    lo, hi = float(np.mean(below)), float(np.mean(above))
    return lo, 1.0 - lo - hi, hi


#: where a step outside the NEES band lies: the first PAYLOAD_AFTER_S of the run (the filter
#: finding the crane from its first sample), PAYLOAD_AFTER_S after a payload change, the rest
PHASES = ("start", "after_change", "running")


def tails_by_phase(t_s: np.ndarray, values: np.ndarray, dof: int, changes: list[float],
                   band: float = NEES_BAND) -> dict:
    """tails()'s shares below and above the band split by PHASES: for each phase the share of
    the run's steps in it ("steps") and the shares of the run's steps that lie in it below and
    above the band (each summed over the phases gives tails()'s). A change within the start
    counts as the start; NaN counts above, as in tails()."""
    n = max(len(values), 1)
    below, above = _outside(values, dof, band)
    start = t_s < PAYLOAD_AFTER_S
    after = np.zeros(len(t_s), dtype=bool)
    for c in changes:
        after |= (t_s >= c) & (t_s < c + PAYLOAD_AFTER_S)
    after &= ~start
    out = {}
    for name, mask in zip(PHASES, (start, after, ~(start | after)), strict=True):
        out[name] = {"steps": float(mask.sum() / n), "below": float((below & mask).sum() / n),
                     "above": float((above & mask).sum() / n)}
    return out


def settle_times(t_s: np.ndarray, err: np.ndarray, steps: list[float]) -> list[float]:
    """For each payload step time, the seconds until every state's error is back within its
    pre-step level (see SETTLE_FLOOR) and stays there for SETTLE_HOLD_S; NaN: never in the
    run."""
    out = []
    dt = float(np.median(np.diff(t_s))) if len(t_s) > 1 else 1e-3
    hold = max(int(round(SETTLE_HOLD_S / dt)), 1)
    for ts in steps:
        before = (t_s >= ts - SETTLE_BEFORE_S) & (t_s < ts)
        k0 = int(np.searchsorted(t_s, ts))
        if not before.any() or k0 + hold >= len(t_s):
            out.append(math.nan)
            continue
        rms = np.sqrt(np.nanmean(err[before] ** 2, axis=0))
        limit = np.maximum(2 * rms, SETTLE_FLOOR)
        good = np.all(np.abs(err[k0:]) <= limit, axis=1)
        # the first k with good[k : k + hold] all true: a run of `hold` good steps
        run = np.convolve(good.astype(np.int64), np.ones(hold, np.int64), "valid")
        hits = np.flatnonzero(run == hold)
        out.append(float(t_s[k0 + hits[0]] - ts) if hits.size else math.nan)
    return out


def payload_figures(t_s: np.ndarray, est: np.ndarray, sigma: np.ndarray, true_kg: np.ndarray,
                    changes: list[float]) -> dict:
    """The payload estimate against the truth: RMSE (kg); for the start and each change at
    the times ``changes``, the largest |error| from PAYLOAD_AFTER_S after it to the next
    change or the end (NaN where that stretch is empty); the share of steps whose |error| is
    within Z95 sigma."""
    err = est - true_kg
    bounds = [0.0, *changes, math.inf]
    after = []
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        seg = (t_s >= a + PAYLOAD_AFTER_S) & (t_s < b)
        after.append(float(np.nanmax(np.abs(err[seg]))) if seg.any() else math.nan)
    with np.errstate(divide="ignore", invalid="ignore"):  # a sigma of 0 covers no error
        z = np.abs(err) / sigma
    return {"rmse_kg": float(np.sqrt(np.nanmean(err ** 2))), "after_change_kg": after,
            "coverage": float(np.mean(z <= Z95))}


def run_metrics(run, truth: np.ndarray, n_measured: int, payload_steps: list[float],
                divergences: int, true_payload_kg: np.ndarray | None = None) -> dict:
    """The figures of one observer run (a Run) against the twin's truth rows (and the true
    payload at each of them, for an observer that estimates it)."""
    x_true = np.column_stack([truth[s] for s in STATE_NAMES])
    err = run.x - x_true
    t_s = (truth["t_ns"] - truth["t_ns"][0]) * 1e-9
    n = nees(run.x, run.P, x_true)
    nis = run.nis[np.isfinite(run.nis)]
    settle = settle_times(t_s, err, payload_steps)
    below, inside, above = tails(n, len(STATE_NAMES))
    return {
        "rmse": {s: float(np.sqrt(np.nanmean(err[:, i] ** 2)))
                 for i, s in enumerate(STATE_NAMES)},
        "nees_coverage": inside,
        "nees_below": below,
        "nees_above": above,
        "nees_by_phase": tails_by_phase(t_s, n, len(STATE_NAMES), payload_steps),
        "nees_median": float(np.nanmedian(n)) if np.isfinite(n).any() else math.nan,
        "nis_per_channel": (float(np.mean(nis)) / n_measured
                            if n_measured and nis.size else math.nan),
        "sigma_median": {s: float(np.nanmedian(run.sigma[:, i]))
                         for i, s in enumerate(STATE_NAMES)},
        "settle_s": settle,
        "divergences": int(divergences),
        "payload": (payload_figures(t_s, *est, true_payload_kg, payload_steps)
                    if (est := run.unknown("payload_kg")) is not None
                    and true_payload_kg is not None else None),
    }
