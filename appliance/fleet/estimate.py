"""``boomstate fleet estimate``: ``estimate`` over many recordings on dask.distributed.

One task per recording (a whole recording is seconds of work: the scheduler's few ms a task
are far below 5% of it). Each task writes the recording's estimate CSV and its summary row
(JSON) into the output folder, both under a name made of the file's stem and a digest of its
absolute path, each to a temporary name first and then renamed: a finished recording is
found again by its row, whose ``source`` (path, size, mtime) must still match, and skipped on
the next run. A recording that fails is a row with its error, never the end of the fleet; it
is tried again on the next run. Workers build the observer once before their first task
(``warm_worker``), so that no task compiles or loads kernels.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
from pathlib import Path

import numpy as np

#: the fleet table's columns, in order (the RMSE columns where a truth or a held-out sensor
#: exists)
TABLE = "fleet.csv"


def output_stem(path: Path) -> str:
    digest = hashlib.sha256(str(path.resolve()).encode()).hexdigest()[:10]
    return f"{path.stem}-{digest}"


def source_of(path: Path) -> dict:
    st = path.stat()
    return {"path": str(path.resolve()), "size": st.st_size, "mtime_ns": st.st_mtime_ns}


def wear_figures(sensors: np.ndarray, p: np.ndarray) -> dict:
    """Cylinder travel (m, the sum of |ds|) and load cycles (half the sign changes of the
    net force about its mean) per cylinder: what wears seals and pins."""
    from observers.model import layout as L

    out = {}
    for i, (s, a, b) in enumerate((("s1", "p1a", "p1b"), ("s2", "p2a", "p2b")), start=1):
        x = sensors[s][np.isfinite(sensors[s])]
        out[f"travel_{i}_m"] = float(np.abs(np.diff(x)).sum()) if x.size > 1 else 0.0
        f = sensors[a] * p[L.AREA_A] - sensors[b] * p[L.AREA_B]
        f = f[np.isfinite(f)]
        if f.size > 1:
            sign = np.sign(f - f.mean())
            sign = sign[sign != 0]
            out[f"load_cycles_{i}"] = int(np.count_nonzero(np.diff(sign))) // 2
        else:
            out[f"load_cycles_{i}"] = 0
    return out


def estimate_one(path: str, out_dir: str, sensors: str = "gyro1,s2", observer: str = "ukf",
                 particles: int | None = None, run_id: str = "") -> dict:
    """One recording: its estimate CSV and summary row in ``out_dir``; the row (with
    ``skipped`` where an earlier run finished it, ``error`` where it failed). ``run_id``
    marks the rows this run writes: a row of the same run found already is this task's own
    work, done by a worker that was lost before it could report it (the scheduler ran the
    task again), and counts as done, not skipped."""
    src, out = Path(path), Path(out_dir)
    stem = output_stem(src)
    row_file = out / f"{stem}.json"
    try:
        source = source_of(src)
        if row_file.exists():
            done = json.loads(row_file.read_text())
            if done.get("source") == source:
                return {**done, "skipped": not run_id or done.get("run") != run_id}
        from appliance.offline import run_estimate
        from appliance.recording.files import load
        from appliance.recording.summary import summarise
        from observers.model.params import load_params

        rec = load(src)
        info = summarise(rec)
        csv = out / f"{stem}.csv"
        tmp = out / f".{stem}.{os.getpid()}.csv"
        r = run_estimate(src, sensors, tmp, observer=observer,
                         particles=particles if observer == "pf" else None, rec=rec)
        os.replace(tmp, csv)
        row = {"recording": str(src), "source": source, "run": run_id, "estimate": csv.name,
               "observer": observer, "sensors": r["sensors"], "samples": info["samples"],
               "duration_s": info["duration_s"], "gaps": len(info["gaps"]),
               "missing_samples": sum(g["missing_samples"] for g in info["gaps"]),
               "truncated": info["truncated"], "calc_s": r["calc_s"],
               "rmse": r["rmse"], "rmse_vs_measured": r["rmse_vs_measured"],
               "mismatch_share": r["mismatch_share"], "divergences": r["divergences"],
               "payload_kg": r.get("augmented", {}).get("payload_kg", {}).get("final"),
               **wear_figures(rec.sensors, load_params().vector())}
        tmp_row = out / f".{stem}.{os.getpid()}.json"
        tmp_row.write_text(json.dumps(row, default=_json_default))
        os.replace(tmp_row, row_file)
        return {**row, "skipped": False}
    except Exception as e:  # noqa: BLE001 (one broken recording is a row, not the fleet's end)
        return {"recording": str(src), "error": f"{type(e).__name__}: {e}", "skipped": False}


def _json_default(v):
    if isinstance(v, np.generic):
        return v.item()
    return repr(v)


def warm_worker(observer: str = "ukf", particles: int | None = None) -> str:
    """Build the observer (or each of "ukf,pf") once on a worker (its kernels loaded,
    compiled where the cache is cold), before any task; and sets the worker up for one task
    per core (one_task_per_core)."""
    from appliance.recording.files import warm_up as warm_up_files
    from observers.factory import make_observer, warm_up

    one_task_per_core()
    for kind in observer.split(","):
        warm_up(make_observer(kind, particles=particles if kind == "pf" else None))
    warm_up_files()
    return f"{observer} ready"


def one_task_per_core() -> None:
    """A worker's process as the cluster uses it, a task per core: each task on its own
    thread alone (the reader's pool and the CSV's writing thread beside the estimate only
    compete with the other workers' tasks), and the allocator reusing the memory a task
    frees (appliance.core.allocator). 24 recordings of 40 s on two workers of the 2-core
    machine: 7.3 s before, 5.3-5.7 s with the allocator's setting, 4.8-5.1 s with both."""
    from appliance import offline
    from appliance.core.allocator import keep_freed_memory
    from appliance.recording import json_rows

    keep_freed_memory()
    json_rows.set_parse_threads(1)
    offline.set_write_beside(False)


def _warm_plugin(observer: str, particles: int | None):
    """A dask worker plugin that runs ``warm_worker`` when a worker starts (or joins)."""
    from distributed.diagnostics.plugin import WorkerPlugin

    class WarmWorker(WorkerPlugin):
        def setup(self, worker) -> None:
            warm_worker(observer, particles)

    return WarmWorker()


def flat_row(row: dict) -> dict:
    """A row as flat columns for the fleet table."""
    out = {k: v for k, v in row.items() if not isinstance(v, dict) and k != "source"}
    for key in ("rmse", "rmse_vs_measured"):
        for s, v in (row.get(key) or {}).items():
            out[f"{key}_{s}"] = v
    return out


def write_table(rows: list[dict], out_dir: Path, name: str = TABLE) -> Path:
    """A table of rows as CSV (and Parquet beside it where pyarrow is installed)."""
    import csv

    flat = [flat_row(r) for r in rows]
    cols = list(dict.fromkeys(k for r in flat for k in r))
    path = out_dir / name
    tmp = out_dir / f".{name}.{os.getpid()}"
    with tmp.open("w", newline="") as fh:
        w = csv.DictWriter(fh, cols, extrasaction="ignore")
        w.writeheader()
        for r in flat:
            w.writerow({k: ("" if v is None or (isinstance(v, float) and math.isnan(v))
                            else v) for k, v in r.items()})
    os.replace(tmp, path)
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return path
    pq.write_table(pa.Table.from_pylist(flat), path.with_suffix(".parquet"))
    return path


@contextlib.contextmanager
def cluster_client(scheduler: str | None, workers: int | None, observer: str,
                   particles: int | None):
    """A dask Client: of the running cluster at ``scheduler``, else of a LocalCluster of
    ``workers`` processes (one per core by default) that closes with it. Every worker, and
    one that joins later (a restarted one), builds the observer before its first task."""
    from distributed import Client, LocalCluster

    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        # the scheduler's HTTP server (the dashboard, where bokeh is installed) on a free
        # port: a fixed one collides with another cluster on the machine
        cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                               processes=True, dashboard_address="127.0.0.1:0")
        client = Client(cluster)
    try:
        client.register_plugin(_warm_plugin(observer, particles), name="boomstate-warm")
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def fleet_estimate(paths: list[Path], out_dir: Path, scheduler: str | None = None,
                   workers: int | None = None, sensors: str = "gyro1,s2",
                   observer: str = "ukf", particles: int | None = None,
                   progress=None) -> dict:
    """Every recording through ``estimate_one`` on a cluster (``scheduler``'s, else a
    LocalCluster of ``workers`` processes, one per core by default); the rows in the order
    of ``paths`` and the run's figures."""
    import time

    from distributed import as_completed

    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with cluster_client(scheduler, workers, observer, particles) as client:
        t_warm = time.perf_counter()
        futures = client.map(estimate_one, [str(p) for p in paths], out_dir=str(out_dir),
                             sensors=sensors, observer=observer, particles=particles,
                             run_id=os.urandom(8).hex(), pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        rows: list[dict | None] = [None] * len(paths)
        for n, f in enumerate(as_completed(futures), start=1):
            rows[index[f.key]] = f.result()
            if progress is not None:
                progress(n, len(paths))
        nworkers = len(client.scheduler_info()["workers"])
    wall = time.perf_counter() - t0
    for tmp in out_dir.glob(".*"):  # a worker killed mid-task leaves its temporary behind
        # (the row's, the CSV's, or the CSV writer's own .part beside that)
        if tmp.suffix in (".csv", ".json", ".part") and tmp.is_file():
            tmp.unlink(missing_ok=True)
    table = write_table([r for r in rows if r], out_dir)
    return {"rows": rows, "table": str(table), "workers": nworkers, "wall_s": wall,
            "warm_s": t_warm - t0,
            "done": sum(1 for r in rows if "error" not in r and not r["skipped"]),
            "skipped": sum(1 for r in rows if r.get("skipped")),
            "failed": sum(1 for r in rows if "error" in r)}
