"""Runs the suite on every core: one task per crane (the twin simulated once, then every
observer with every sensor set on it), a progress line, and the summary table."""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable

import numpy as np

from appliance.core.channels import STATE_NAMES, parse_sensor_set
from appliance.evaluate.metrics import PAYLOAD_AFTER_S, PHASES, run_metrics
from appliance.evaluate.suite import PAPER, SuiteRun
from appliance.tare import measure_tare
from drivers.twin.source import TwinSettings, simulate
from observers.estimate import estimate
from observers.factory import make_observer
from observers.model.params import CraneParams, load_params

#: the payload target: within this of the truth PAYLOAD_AFTER_S after each change
PAYLOAD_TOLERANCE_KG = 10.0
#: the commissioning cycle's sensors are drawn from the run's seed plus this: the same crane
#: (its plant's draw) on another day, with other sensor biases and noise
COMMISSION_SEED_OFFSET = 1000
#: the commissioning cycle: the work cycle once, the grapple empty
COMMISSION_S = 40.0


@functools.lru_cache(maxsize=16)
def commissioning_tare(seed: int, perturbation: float) -> float:
    """The tare (kg) an installer measures on the suite's crane ``seed`` (``perturbation``: its
    plant), new, with the grapple empty, as ``boomstate tare`` does (appliance.tare): its
    cylinders' wear and the run's sensor biases come later and stay unknown."""
    settings = TwinSettings(seed=seed + COMMISSION_SEED_OFFSET, plant_seed=seed,
                            duration_s=COMMISSION_S, perturbation=perturbation)
    sensors, _ = simulate(settings)
    return measure_tare(sensors, load_params()).tare_kg


def run_observer(kind: str, sensors: np.ndarray, sensor_set: str, particles: int | None,
                 seed: int, params: CraneParams | None = None, tunings: dict | None = None):
    """One observer over sensor rows with one sensor set: (its Run, the observer, seconds
    of calculation). The particle filter on one core (a task's share of the machine), from
    ``seed``; ``params`` the crane as the observer knows it (None: the shipped one);
    ``tunings`` each observer's tuning by kind (None: the shipped one)."""
    pf = kind == "pf"
    obs = make_observer(kind, particles=particles if pf else None, seed=seed if pf else None,
                        backend="serial" if pf else None, params=params,
                        tuning=(tunings or {}).get(kind))
    t0 = time.perf_counter()
    result = estimate(obs, sensors, parse_sensor_set(sensor_set))
    return result, obs, time.perf_counter() - t0


def evaluate_run(run: SuiteRun, observers: tuple[str, ...], sensor_sets: tuple[str, ...],
                 particles: int, tare: bool = True, tunings: dict | None = None) -> list[dict]:
    """Every observer with every sensor set on one crane of the suite: a row each. With
    ``tare``, the observers know the crane as tared at its commissioning; ``tunings``: each
    observer's tuning by kind (None: the shipped ones)."""
    sensors, truth = simulate(run.settings)
    true_kg = run.settings.payload((truth["t_ns"] - truth["t_ns"][0]) * 1e-9)
    tare_kg = commissioning_tare(run.settings.seed, run.settings.perturbation) if tare else 0.0
    params = load_params().with_tare(tare_kg, "boomstate evaluate: commissioning") if tare \
        else None
    rows = []
    for kind in observers:
        for sensor_set in sensor_sets:
            result, obs, calc = run_observer(kind, sensors, sensor_set, particles,
                                             run.settings.seed, params, tunings)
            mask = parse_sensor_set(sensor_set)
            m = run_metrics(result, truth, int(mask.sum()), run.payload_steps,
                            obs.counters()["divergences"], true_kg)
            rows.append({"run": run.name, "seed": run.settings.seed, "observer": kind,
                         "sensors": sensor_set, "calc_s": calc, "tare_kg": tare_kg,
                         "twin": run.settings.as_metadata(), **m})
    return rows


def evaluate_suite(runs: list[SuiteRun], observers: tuple[str, ...],
                   sensor_sets: tuple[str, ...], particles: int = 1024,
                   workers: int | None = None,
                   progress: Callable[[int], None] | None = None,
                   scheduler: str | None = None, tare: bool = True,
                   tunings: dict | None = None) -> list[dict]:
    """Every run of the suite through every observer and sensor set; rows in the suite's
    order, progress(runs done) after each run. On the fleet's engine (dask.distributed:
    the running cluster at ``scheduler``, else a LocalCluster of ``workers`` processes, one
    per core by default, its workers warmed before their first task); in this process with
    workers=1 and no scheduler. ``tare``: each crane tared at its commissioning first
    (:func:`commissioning_tare`); ``tunings``: each observer's tuning by kind, loaded here
    and sent with the tasks (None: the shipped ones)."""
    progress = progress or (lambda done: None)
    results: dict[int, list[dict]] = {}
    if workers == 1 and scheduler is None:
        for i, r in enumerate(runs):
            results[i] = evaluate_run(r, observers, sensor_sets, particles, tare, tunings)
            progress(i + 1)
        return [row for i in range(len(runs)) for row in results[i]]
    from distributed import as_completed

    from appliance.fleet.estimate import cluster_client

    with cluster_client(scheduler, workers, ",".join(observers), particles) as client:
        futures = client.map(evaluate_run, runs, observers=observers, sensor_sets=sensor_sets,
                             particles=particles, tare=tare, tunings=tunings, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        for f in as_completed(futures):
            results[index[f.key]] = f.result()
            progress(len(results))
    return [row for i in range(len(runs)) for row in results[i]]


def _median(values) -> float:
    v = [x for x in values if x is not None and math.isfinite(x)]
    return float(np.median(v)) if v else math.nan


def summarise(rows: list[dict]) -> list[dict]:
    """Per observer and sensor set: medians over the runs (RMSE per state, NEES coverage and
    its worst run, NIS per channel, settling time), never-settled steps, divergences."""
    out = []
    keys = list(dict.fromkeys((r["observer"], r["sensors"]) for r in rows))
    for kind, sensor_set in keys:
        mine = [r for r in rows if r["observer"] == kind and r["sensors"] == sensor_set]
        settle = [s for r in mine for s in r["settle_s"]]
        out.append({
            "observer": kind, "sensors": sensor_set, "runs": len(mine),
            "rmse": {s: _median(r["rmse"][s] for r in mine) for s in STATE_NAMES},
            "nees_coverage": _median(r["nees_coverage"] for r in mine),
            "nees_coverage_min": min(r["nees_coverage"] for r in mine),
            # where the rest of the steps fall: below the band a sigma too cautious, above
            # it one too confident
            "nees_below": _median(r["nees_below"] for r in mine),
            "nees_above": _median(r["nees_above"] for r in mine),
            "nees_by_phase": _phase_means(mine),
            "nis_per_channel": _median(r["nis_per_channel"] for r in mine),
            "settle_s": _median(settle), "never_settled": sum(not math.isfinite(s)
                                                              for s in settle),
            "payload_steps": len(settle),
            "divergences": sum(r["divergences"] for r in mine),
            "paper": PAPER.get(kind) if sensor_set == "gyro1,s2" else None,
            "payload": _payload_summary([r["payload"] for r in mine if r.get("payload")]),
        })
    return out


def _phase_means(runs: list[dict]) -> dict:
    """Where the steps outside the NEES band lie (metrics.tails_by_phase): means over the
    runs, not medians, so that the phases' shares add up to the mean below and above."""
    return {ph: {k: float(np.mean([r["nees_by_phase"][ph][k] for r in runs]))
                 for k in ("steps", "below", "above")} for ph in PHASES}


def _stretches(after: list[float]) -> dict:
    """The median and the worst of the errors PAYLOAD_AFTER_S after a change (NaN: a
    stretch too short to judge), and the share within PAYLOAD_TOLERANCE_KG."""
    after = [a for a in after if math.isfinite(a)]
    return {"median_kg": _median(after), "max_kg": max(after, default=math.nan),
            "within_tolerance": (sum(a <= PAYLOAD_TOLERANCE_KG for a in after) / len(after)
                                 if after else math.nan), "stretches": len(after)}


def _payload_summary(runs: list[dict]) -> dict | None:
    """The payload's figures over the runs that estimated it: median RMSE, the median and
    the worst error PAYLOAD_AFTER_S after a change (the start included), the share of those
    within PAYLOAD_TOLERANCE_KG, the median and the worst sigma coverage; and the same
    apart for the start (the filter finding a load it started with or without) and for the
    log's changes (gripped or let go: what the payload target is about)."""
    if not runs:
        return None
    every = _stretches([a for r in runs for a in r["after_change_kg"]])
    return {"runs": len(runs), "rmse_kg": _median(r["rmse_kg"] for r in runs),
            "after_change_kg": every["median_kg"], "after_change_max_kg": every["max_kg"],
            "within_tolerance": every["within_tolerance"],
            "after_start": _stretches([r["after_change_kg"][0] for r in runs]),
            "after_step": _stretches([a for r in runs for a in r["after_change_kg"][1:]]),
            "coverage": _median(r["coverage"] for r in runs),
            "coverage_min": min(r["coverage"] for r in runs)}


def _f(v: float, width: int = 8, digits: int = 4) -> str:
    return f"{v:{width}.{digits}f}" if v is not None and math.isfinite(v) else f"{'-':>{width}}"


def format_table(summary: list[dict], header: str) -> str:
    lines = [header, "",
             "medians over the runs     RMSE: theta1   omega1   theta2   omega2   "
             "NEES cov (worst) lo/hi  NIS/ch  settle s  div",
             "                                  rad    rad/s      rad    rad/s"]
    for s in summary:
        r = s["rmse"]
        settle = (_f(s["settle_s"], 6, 2) + (f" ({s['never_settled']} never)"
                                              if s["never_settled"] else "")
                  if s["payload_steps"] else "     -")
        lines.append(f"  {s['observer']:<4} {s['sensors']:<16}     "
                     + " ".join(_f(r[k]) for k in STATE_NAMES)
                     + f"   {_f(s['nees_coverage'], 5, 2)} ({_f(s['nees_coverage_min'], 4, 2)})"
                     + f" {_f(s['nees_below'], 4, 2)}/{_f(s['nees_above'], 4, 2)}"
                     + f"  {_f(s['nis_per_channel'], 6, 1)}  {settle}  {s['divergences']}")
        if s["paper"]:
            p = s["paper"]
            lines.append(f"  {'':4} {'  the paper':<16}     {_f(p['theta1'])} {'-':>8} "
                         f"{_f(p['theta2'])} {_f(p['omega2'])}")
    return "\n".join(lines + phase_table(summary) + payload_table(summary))


def phase_table(summary: list[dict]) -> list[str]:
    """Where the steps outside the NEES band lie, below / above it, as shares of the runs'
    steps (means over the runs): a sigma too cautious (below) or too confident (above) while
    the filter finds the crane, after a payload change, or in running."""
    ph = summary[0]["nees_by_phase"] if summary else None
    if not ph:
        return []
    share = " ".join(f"{ph[p]['steps']:.2f}" for p in PHASES)
    lines = ["", "where the steps outside the NEES band lie, below/above it: shares of all steps,",
             f"means over the runs (the phases hold {share} of the steps)",
             f"{'':23}{'first ' + format(PAYLOAD_AFTER_S, 'g') + ' s':>13}"
             f"{format(PAYLOAD_AFTER_S, 'g') + ' s after a change':>21}{'the rest':>13}{'all':>13}"]
    for s in summary:
        p = s["nees_by_phase"]
        cells = [f"{p[k]['below']:.3f}/{p[k]['above']:.3f}" for k in PHASES]
        lo = sum(p[k]["below"] for k in PHASES)
        hi = sum(p[k]["above"] for k in PHASES)
        lines.append(f"  {s['observer']:<4} {s['sensors']:<16}{cells[0]:>13}{cells[1]:>21}"
                     f"{cells[2]:>13}{f'{lo:.3f}/{hi:.3f}':>13}")
    return lines


def payload_table(summary: list[dict]) -> list[str]:
    """The payload's lines, for the sets whose observer estimated it (none: no lines): after
    the start and after the log's changes apart (the median and the worst of the stretches'
    worst errors, the share within the tolerance)."""
    rows = [s for s in summary if s.get("payload")]
    if not rows:
        return []
    stretch = f"{'median':>9}{'worst':>8}{'within':>7}"
    lines = ["", f"the payload, kg: the worst error of each stretch from {PAYLOAD_AFTER_S:g} s "
             "after the start or a change",
             f"to the next (within {PAYLOAD_TOLERANCE_KG:g} kg: the share of those stretches)",
             f"{'':31}{'after the start':^24}{'after a change':^24}".rstrip(),
             f"{'':23}{'RMSE':>8}{stretch}{stretch}   sigma cov (worst)"]
    for s in rows:
        q = s["payload"]
        cells = "".join(f"  {_f(st['median_kg'], 7, 1)} {_f(st['max_kg'], 7, 1)}"
                        f"   {_f(st['within_tolerance'], 4, 2)}"
                        for st in (q["after_start"], q["after_step"]))
        lines.append(f"  {s['observer']:<4} {s['sensors']:<16} {_f(q['rmse_kg'], 7, 1)}"
                     f"{cells}      {_f(q['coverage'], 5, 2)} ({_f(q['coverage_min'], 4, 2)})")
    return lines
