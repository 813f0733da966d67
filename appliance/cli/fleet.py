"""``boomstate fleet estimate`` and ``fleet study``: many recordings on dask.distributed
(appliance.fleet.estimate, appliance.fleet.study)."""

from __future__ import annotations

import argparse
import glob
import json
import math
from pathlib import Path

from appliance.cli.args import count, observer_kinds, sensor_sets
from appliance.core.errors import BoomstateError


def _paths(patterns: list[str]) -> list[Path]:
    out: list[Path] = []
    for pat in patterns:
        hits = sorted(glob.glob(pat, recursive=True)) if any(c in pat for c in "*?[") \
            else [pat]
        for h in hits:
            p = Path(h)
            out += sorted(p.glob("*.mcap")) + sorted(p.glob("*.csv")) if p.is_dir() else [p]
    if not out:
        raise BoomstateError(f"fleet: no recordings match {' '.join(patterns)}")
    return list(dict.fromkeys(out))


def cmd_fleet_estimate(a: argparse.Namespace) -> int:
    from appliance.core.progress import Progress
    from appliance.fleet.estimate import fleet_estimate

    paths = _paths(a.paths)
    with Progress("fleet", len(paths), "recordings", enabled=None if not a.json else False,
                  delay_s=0.0) as bar:
        r = fleet_estimate(paths, a.out, a.scheduler, a.workers, a.sensors, a.observer,
                           a.particles, lambda done, total: bar.update(done))
    if a.json:
        print(json.dumps(r, default=str))
        return 0 if not r["failed"] else 1
    rows = [x for x in r["rows"] if "error" not in x]
    print(f"boomstate fleet estimate: {len(paths)} recordings on {r['workers']} workers in "
          f"{r['wall_s']:.1f} s (workers warm after {r['warm_s']:.1f} s): {r['done']} "
          f"estimated, {r['skipped']} already done, {r['failed']} failed")
    for x in r["rows"]:
        if "error" in x:
            print(f"  FAILED {x['recording']}: {x['error']}")
    rmse = [x["rmse"] for x in rows if x.get("rmse")]
    if rmse:
        print("  median RMSE against /truth over the fleet:")
        for s in rmse[0]:
            vals = sorted(v[s] for v in rmse if v[s] is not None and math.isfinite(v[s]))
            if vals:
                print(f"    {s:<8} {vals[len(vals) // 2]:10.4f}")
    print(f"  table: {r['table']}")
    return 0 if not r["failed"] else 1


def cmd_fleet_study(a: argparse.Namespace) -> int:
    from appliance.core.progress import Progress
    from appliance.fleet.study import fleet_study

    paths = _paths(a.paths)
    observers = observer_kinds(a.observers)
    sets = sensor_sets(a.sets, None)
    with Progress("study", len(paths), "recordings", enabled=None if not a.json else False,
                  delay_s=0.0) as bar:
        r = fleet_study(paths, a.out, observers, sets, a.scheduler, a.workers, a.particles,
                        lambda done, total: bar.update(done))
    if a.json:
        print(json.dumps({k: v for k, v in r.items() if k != "rows"}, default=str))
        return 0 if not r["failed"] else 1
    print(r["report"])
    for x in r["failed"]:
        print(f"  FAILED {x['recording']}: {x['error']}")
    print(f"  table: {r['table']}; plot: {r['plot']}; {r['wall_s']:.1f} s")
    return 0 if not r["failed"] else 1


def register(sub) -> None:
    sp = sub.add_parser("fleet", help="many recordings on a dask.distributed cluster")
    fsub = sp.add_subparsers(dest="fleet_command", required=True, metavar="ACTION")
    e = fsub.add_parser("estimate", help="estimate over many recordings: an estimate file "
                                         "and a summary row each, and the fleet table")
    e.add_argument("paths", nargs="+", help="recordings, folders or glob patterns")
    e.add_argument("--out", type=Path, required=True, help="output folder")
    e.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="a running dask scheduler (default: a LocalCluster)")
    e.add_argument("--workers", type=count, help="LocalCluster processes (default: one a core)")
    e.add_argument("--sensors", default="gyro1,s2")
    e.add_argument("--observer", choices=["ukf", "pf"], default="ukf")
    e.add_argument("--particles", type=count)
    e.add_argument("--json", action="store_true", help="print one JSON object")
    e.set_defaults(func=cmd_fleet_estimate)
    st = fsub.add_parser("study", help="which sensors can the observer replace: every "
                                       "recording with each sensor set, the removed "
                                       "channels' error, a report and a plot")
    st.add_argument("paths", nargs="+", help="recordings, folders or glob patterns")
    st.add_argument("--out", type=Path, required=True, help="output folder")
    st.add_argument("--sets", help="sensor sets separated by ';' (default: every set with "
                                   "one channel removed)")
    st.add_argument("--observers", default="ukf", help="ukf, pf or ukf,pf (default ukf)")
    st.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                    help="a running dask scheduler (default: a LocalCluster)")
    st.add_argument("--workers", type=count, help="LocalCluster processes (default: one a core)")
    st.add_argument("--particles", type=count)
    st.add_argument("--json", action="store_true", help="print one JSON object")
    st.set_defaults(func=cmd_fleet_study)
