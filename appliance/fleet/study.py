"""``boomstate fleet study``: which sensors can the observer replace, and how well?

For every recording, each observer with each sensor set asked for (default: every set with
one measured channel removed) is run over the recorded sensors, and the states the removed
channels measured (s1: theta1, s2: theta2, gyro1: omega1 and omega2, gyro2: omega2) are
compared with the reference: the recording's truth where it has one (simulated), else the
full-sensor estimate (the UKF with every channel). One task per recording on the same dask
cluster as ``fleet estimate``. Per recording and set: the RMSE and 95th percentile of the
removed state's error, NEES coverage (with a truth), divergences, the payload the crane
lifted (the full-sensor estimate's, a virtual sensor the filter carries) and the crane.
The report: per set, the median and 95th percentile over the fleet of those errors, the
median coverage and the divergences, a table and a plot (PNG) of error against payload and
against the crane.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from appliance.core.channels import STATE_NAMES

MEASURED = ("s1", "s2", "gyro1", "gyro2")
#: the states a channel's removal turns into virtual sensors (omega2 is gyro2 - gyro1)
STATES_OF = {"s1": ("theta1",), "s2": ("theta2",), "gyro1": ("omega1", "omega2"),
             "gyro2": ("omega2",)}
REPORT, TABLE, PLOT = "study.txt", "study.csv", "study.png"


def default_sets() -> tuple[str, ...]:
    """Every set with one measured channel removed."""
    return tuple(",".join(c for c in MEASURED if c != gone) for gone in MEASURED)


def removed(sensor_set: str) -> tuple[str, ...]:
    on = {c.strip() for c in sensor_set.split(",")} if sensor_set != "all" else set(MEASURED)
    return tuple(c for c in MEASURED if c not in on)


def virtual_states(sensor_set: str) -> tuple[str, ...]:
    return tuple(dict.fromkeys(s for c in removed(sensor_set) for s in STATES_OF[c]))


def _payload_lifted(run) -> float:
    """The heaviest load the crane held (kg): the 95th percentile of the estimate's payload
    (NaN where the sensor set does not estimate it)."""
    try:
        mean, _ = run.unknown("payload_kg")
    except (KeyError, ValueError):
        return math.nan
    ok = np.isfinite(mean)
    return float(np.percentile(mean[ok], 95)) if ok.any() else math.nan


def study_one(path: str, observers: tuple[str, ...], sets: tuple[str, ...],
              particles: int | None = None) -> list[dict]:
    """One recording through every observer and set: a row each (or one row with the
    error, where the recording cannot be read)."""
    from appliance.evaluate.metrics import nees, tails
    from appliance.evaluate.runner import run_observer
    from appliance.recording.files import load

    src = Path(path)
    try:
        rec = load(src)
        full, _, _ = run_observer("ukf", rec.sensors, "all", None, 0)
        if rec.truth is not None:
            ref = np.column_stack([rec.truth[s] for s in STATE_NAMES])
            against = "truth"
        else:
            ref, against = full.x, "full-sensor estimate"
        payload = _payload_lifted(full)
        rows = []
        for kind in observers:
            for k, sensor_set in enumerate(sets):
                run, obs, _ = run_observer(kind, rec.sensors, sensor_set, particles, 1000 + k)
                row = {"recording": str(src), "crane": src.stem, "observer": kind,
                       "sensors": sensor_set, "removed": ",".join(removed(sensor_set)),
                       "against": against, "payload_kg": payload,
                       "divergences": obs.counters().get("divergences", 0)}
                for st in virtual_states(sensor_set):
                    i = STATE_NAMES.index(st)
                    e = np.abs(run.x[:, i] - ref[:, i])
                    e = e[np.isfinite(e)]
                    row[f"rmse_{st}"] = float(np.sqrt(np.mean(e ** 2))) if e.size else math.nan
                    row[f"p95_{st}"] = float(np.percentile(e, 95)) if e.size else math.nan
                if rec.truth is not None:
                    row["nees_coverage"] = tails(nees(run.x, run.P, ref), len(STATE_NAMES))[1]
                rows.append(row)
        return rows
    except Exception as e:  # noqa: BLE001 (one broken recording is a row, not the study's end)
        return [{"recording": str(src), "error": f"{type(e).__name__}: {e}"}]


def summarise(rows: list[dict]) -> list[dict]:
    """Per observer and set: median and 95th percentile over the recordings of each virtual
    state's RMSE, the median NEES coverage, the divergences, the recordings."""
    out = []
    good = [r for r in rows if "error" not in r]
    for key in dict.fromkeys((r["observer"], r["sensors"]) for r in good):
        mine = [r for r in good if (r["observer"], r["sensors"]) == key]
        s = {"observer": key[0], "sensors": key[1], "removed": mine[0]["removed"],
             "recordings": len(mine), "divergences": sum(r["divergences"] for r in mine)}
        for st in virtual_states(key[1]):
            v = np.array([r[f"rmse_{st}"] for r in mine], dtype=float)
            v = v[np.isfinite(v)]
            s[f"median_{st}"] = float(np.median(v)) if v.size else math.nan
            s[f"p95_{st}"] = float(np.percentile(v, 95)) if v.size else math.nan
        cov = [r["nees_coverage"] for r in mine if "nees_coverage" in r]
        s["nees_coverage"] = float(np.median(cov)) if cov else math.nan
        out.append(s)
    return out


UNIT = {"theta1": "rad", "theta2": "rad", "omega1": "rad/s", "omega2": "rad/s"}


def report_text(summary: list[dict], n_recordings: int, against: str) -> str:
    lines = [f"boomstate fleet study: {n_recordings} recordings; each virtual sensor's error "
             f"against the {against}",
             f"  {'observer':8} {'removed':8} {'virtual state':14} {'median RMSE':>12} "
             f"{'p95 RMSE':>10}  {'NEES cov':>8} {'div':>4}"]
    for s in summary:
        for st in virtual_states(s["sensors"]):
            cov = s["nees_coverage"]
            lines.append(f"  {s['observer']:8} {s['removed']:8} {st + ' ' + UNIT[st]:14} "
                         f"{s[f'median_{st}']:12.4f} {s[f'p95_{st}']:10.4f}  "
                         f"{'-' if math.isnan(cov) else f'{cov:.2f}':>8} {s['divergences']:4d}")
    return "\n".join(lines)


def write_plot(rows: list[dict], path: Path) -> Path:
    """Error of each virtual state against the payload lifted (left) and per crane (right),
    a colour per removed channel and observer; log scale."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    good = [r for r in rows if "error" not in r]
    cranes = sorted({r["crane"] for r in good})
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.8), constrained_layout=True)
    for key in dict.fromkeys((r["observer"], r["removed"]) for r in good):
        mine = [r for r in good if (r["observer"], r["removed"]) == key]
        for st in virtual_states(mine[0]["sensors"]):
            label = f"{key[0]}: no {key[1]} -> {st} ({UNIT[st]})"
            y = [r[f"rmse_{st}"] for r in mine]
            a.scatter([r["payload_kg"] for r in mine], y, s=12, label=label)
            b.scatter([cranes.index(r["crane"]) for r in mine], y, s=12, label=label)
    a.set(xlabel="payload lifted (kg, the full-sensor estimate's)", yscale="log",
          ylabel="RMSE of the virtual sensor over the recording",
          title="error against payload")
    b.set(xlabel="crane (recording, by name)", yscale="log", title="error per crane")
    a.legend(fontsize=7)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)
    return path


def fleet_study(paths: list[Path], out_dir: Path, observers: tuple[str, ...] = ("ukf",),
                sets: tuple[str, ...] | None = None, scheduler: str | None = None,
                workers: int | None = None, particles: int | None = None,
                progress=None) -> dict:
    """The study over ``paths`` on a cluster (as fleet_estimate); its table, report and plot
    in ``out_dir``."""
    import time

    from appliance.fleet.estimate import cluster_client, write_table

    sets = sets or default_sets()
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    rows: list[dict] = []
    with cluster_client(scheduler, workers, "ukf", None) as client:
        from distributed import as_completed

        futures = client.map(study_one, [str(p) for p in paths], observers=observers,
                             sets=sets, particles=particles, pure=False)
        for n, f in enumerate(as_completed(futures), start=1):
            rows += f.result()
            if progress is not None:
                progress(n, len(paths))
    rows.sort(key=lambda r: (r["recording"], r.get("observer", ""), r.get("sensors", "")))
    summary = summarise(rows)
    good = [r for r in rows if "error" not in r]
    against = good[0]["against"] if good and len({r["against"] for r in good}) == 1 \
        else "truth or full-sensor estimate"
    text = report_text(summary, len(paths), against)
    table = write_table(rows, out_dir, TABLE)
    (out_dir / REPORT).write_text(text + "\n")
    plot = write_plot(rows, out_dir / PLOT) if good else None
    return {"rows": rows, "summary": summary, "report": text, "table": str(table),
            "plot": str(plot) if plot else None, "wall_s": time.perf_counter() - t0,
            "failed": [r for r in rows if "error" in r]}
