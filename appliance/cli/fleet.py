"""``boomstate fleet estimate``: estimate over many recordings on dask.distributed
(appliance.fleet.estimate)."""

from __future__ import annotations

import argparse
import glob
import json
import math
from pathlib import Path

from appliance.cli.args import count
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
        raise BoomstateError(f"fleet estimate: no recordings match {' '.join(patterns)}")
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
