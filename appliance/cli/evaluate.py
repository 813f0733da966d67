"""``boomstate evaluate``: the observers on the Monte Carlo suite (appliance.evaluate)."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from appliance.cli.args import count, observer_kinds, positive, seed, sensor_sets


def suite_seeds(text: str) -> tuple[int, ...]:
    """--seeds: a count N (the suite's first N seeds: 101, 102, 103, then on from 104) or a
    list of seeds, "201,202,203" (other cranes: the tuning was not chosen on them)."""
    from appliance.evaluate.suite import SEEDS

    if "," not in text:
        n = count(text)
        if n < 1:
            raise argparse.ArgumentTypeError(f"at least one seed, got {text!r}")
        return SEEDS[:n] if n <= len(SEEDS) else tuple(range(SEEDS[0], SEEDS[0] + n))
    seeds = tuple(seed(x.strip()) for x in text.split(","))
    if len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"a seed given twice: {text!r}")
    return seeds


def cmd_evaluate(a: argparse.Namespace) -> int:
    from appliance.core.progress import Progress
    from appliance.evaluate.runner import evaluate_suite, format_table, summarise
    from appliance.evaluate.suite import PAYLOADS, PLANTS, SENSOR_SETS, WEAR, suite
    from observers.tuning import load_pf_tuning, load_tuning

    observers = observer_kinds(a.observers)
    sets = sensor_sets(a.sensors, SENSOR_SETS)  # a bad name fails here, not in a worker
    # a tuning file is read (and a bad one refused) here, and sent with the tasks: a
    # cluster's workers need not have the file
    tunings = None if a.tuning is None else {
        k: (load_tuning if k == "ukf" else load_pf_tuning)(a.tuning) for k in observers}
    seeds = a.seeds
    runs = suite(seeds, a.duration)
    t0 = time.perf_counter()
    with Progress("evaluate", len(runs), "runs", delay_s=0.0) as bar:
        rows = evaluate_suite(runs, observers, sets, a.particles, a.workers, bar.update,
                              a.scheduler, tare=not a.no_tare, tunings=tunings)
    wall = time.perf_counter() - t0
    summary = summarise(rows)
    plural = "s" if len(seeds) > 1 else ""
    header = (f"boomstate evaluate: {len(runs)} runs (seed{plural} "
              f"{', '.join(map(str, seeds))} x "
              f"{len(PAYLOADS)} payloads x {len(WEAR)} wear x {len(PLANTS)} plants), "
              f"{a.duration:g} s each; {', '.join(observers)}; {len(sets)} sensor sets; "
              + ("untared" if a.no_tare else "each crane tared at commissioning")
              + (f"; tuning {a.tuning}" if a.tuning is not None else "")
              + f"; {wall:.0f} s")
    print(format_table(summary, header))
    if a.json is not None:
        a.json.write_text(json.dumps({"suite": {"runs": len(runs), "seeds": list(seeds),
                                                "duration_s": a.duration,
                                                "observers": list(observers),
                                                "sensor_sets": list(sets),
                                                "particles": a.particles, "wall_s": wall,
                                                "tare": not a.no_tare,
                                                "tuning": None if a.tuning is None
                                                else str(a.tuning)},
                                      "summary": summary, "runs": rows}, indent=1))
        print(f"  written to {a.json}")
    return 0


def register(sub) -> None:
    sp = sub.add_parser("evaluate", help="the observers on the Monte Carlo suite of cranes "
                                         "they were not tuned on")
    sp.add_argument("--observers", default="ukf,pf", help="ukf, pf or both (default)")
    sp.add_argument("--sensors", help="sensor sets separated by ';' (default: all; gyro1,s2; "
                                      "s1,s2; gyro1,gyro2; s2,gyro1,gyro2)")
    sp.add_argument("--seeds", type=suite_seeds, default="3",  # argparse converts it too
                    help="seeds per condition: a count (default 3: the suite's 36 runs, "
                         "seeds 101-103) or a list, e.g. 201,202,203 (36 other cranes)")
    sp.add_argument("--duration", type=positive, default=40.0,
                    help="seconds per run (default 40: the work cycle)")
    sp.add_argument("--particles", type=count, default=1024, help="particle filter: N")
    sp.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                    help="run on this dask cluster (default: a LocalCluster of --workers "
                         "processes; --workers 1: in this process)")
    sp.add_argument("--workers", type=count, help="processes (default: one per core)")
    sp.add_argument("--no-tare", action="store_true",
                    help="judge the observers on the cranes untared (default: each tared at "
                         "its commissioning, an empty work cycle on other sensors' draws)")
    sp.add_argument("--tuning", type=Path, metavar="FILE",
                    help="the observers' tuning file (default: the shipped observers.toml)")
    sp.add_argument("--json", type=Path, metavar="FILE", help="write every run's figures")
    sp.set_defaults(func=cmd_evaluate)
