"""``boomstate estimate``: the report of an offline estimate (appliance.offline), beside the
paper's figures."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from appliance.cli.args import count, seed
from appliance.core.channels import STATE_NAMES, STATE_UNITS, parse_sensor_set
from observers.factory import describe_text

#: the paper's UKF RMSE with the gyro1,s2 sensor set (theta1, theta2, omega2)
PAPER_UKF_RMSE = {"theta1": 0.2174, "theta2": 0.0203, "omega2": 0.1401}
#: the paper's particle filter RMSE with the same sensor set
PAPER_PF_RMSE = {"theta1": 0.2684, "theta2": 0.0212, "omega2": 0.1448}


def format_report(name: str, r: dict) -> str:
    who = describe_text(r)
    lines = [f"boomstate estimate: {who} on {name}, sensors {r['sensors']}, "
             f"{r['steps']} steps" + ("  (input truncated)" if r["truncated_input"] else ""),
             "                               seconds",
             f"  reading from file          {r['read_s']:8.3f}",
             f"  calculations               {r['calc_s']:8.3f}   "
             f"({r['calc_s'] / r['steps'] * 1e6:.2f} us per step)",
             f"  writing to file            {r['write_s']:8.3f}"
             + ("   (the rest written beside the calculations)" if r.get("overlapped")
                else ""),
             f"  total                      {r['total_s']:8.3f}",
             f"  steps per second     {r['steps_per_s']:14,.0f}   real-time factor "
             f"{r['realtime_factor']:,.0f}x",
             f"  (kernel start-up, not in the total: {r['startup_s']:.3f} s)"]
    if r["observer"] == "pf":
        lines.append(f"  resampled on {r['resamples']} steps, median ESS "
                     f"{r['ess_median']:.0f}, weight collapses recovered {r['recoveries']}, "
                     f"divergences {r['divergences']}")
    elif r["cholesky_repairs"] or r["divergences"]:
        lines.append(f"  Cholesky repairs {r['cholesky_repairs']}, divergences "
                     f"{r['divergences']}")
    if r.get("tare_kg"):
        lines.append(f"  the crane tared: its jib {r['tare_kg']:+.2f} kg against the model's "
                     "(calibration.jib_mass_offset)")
    if r.get("augmented"):
        lines += ["", "augmented with what this sensor set can observe (boomstate observability)"]
        for name, a in r["augmented"].items():
            lines.append(f"  {name:<11} {a['final']:12.5g} +- {a['sigma']:<10.3g} {a['why']}")
    if r.get("mismatch_share"):
        lines.append(f"  model mismatch flagged on {100 * r['mismatch_share']:.1f}% of the steps")
    if r.get("rmse_vs_measured"):
        lines += ["", "RMSE against the recorded sensors the filter did not use"]
        for st, v in r["rmse_vs_measured"].items():
            lines.append(f"  {st:<8} {STATE_UNITS[st]:<8}         {v:10.4f}")
    if r["rmse"]:
        # the paper measured gyro1,s2 only: its figures beside another set would mislead
        paper_set = np.array_equal(parse_sensor_set(r["sensors"]), parse_sensor_set("gyro1,s2"))
        paper_rmse = PAPER_PF_RMSE if r["observer"] == "pf" else PAPER_UKF_RMSE
        lines += ["", "RMSE against /truth            this run"
                  + (f"   paper {r['observer'].upper()} (gyro1,s2)" if paper_set else "")]
        for s in STATE_NAMES:
            paper = paper_rmse.get(s)
            lines.append(f"  {s:<8} {STATE_UNITS[s]:<8}         {r['rmse'][s]:10.4f}"
                         + ((f"   {paper:.4f}" if paper else "   -") if paper_set else ""))
    return "\n".join(lines)


def cmd_estimate(a: argparse.Namespace) -> int:
    from appliance.cli.estimate import format_report
    from appliance.offline import run_estimate

    r = run_estimate(a.input, a.sensors, a.out, a.params, a.tuning, a.observer, a.particles,
                     a.seed, a.backend, progress=not a.json)
    print(json.dumps(r) if a.json else format_report(str(a.input), r))
    return 0


def register(sub) -> None:
    sp = sub.add_parser("estimate", help="estimate the states over a recording")
    sp.add_argument("input", type=Path, help="recording, .mcap or .csv")
    sp.add_argument("--observer", choices=["ukf", "pf"], default="ukf",
                    help="ukf (default) or pf, the particle filter")
    sp.add_argument("--particles", type=count, help="particle filter: N (default 1024)")
    sp.add_argument("--seed", type=seed, help="particle filter: random seed (default 0)")
    sp.add_argument("--backend", choices=["auto", "cpu", "serial", "parallel", "cuda"],
                    help="particle filter: cpu (one thread or all, by N), serial, parallel, "
                         "cuda (the GPU library); default auto: cuda where there is a GPU, "
                         "else cpu")
    sp.add_argument("--sensors", default="gyro1,s2",
                    help="measured channels, e.g. gyro1,s2 (default), all, none")
    sp.add_argument("--out", type=Path, help="write the estimates: OUT.csv or OUT.mcap")
    sp.add_argument("--json", action="store_true", help="print one JSON object")
    sp.add_argument("--params", type=Path, help="crane parameter file (default: shipped)")
    sp.add_argument("--tuning", type=Path, help="observer tuning file (default: shipped)")
    sp.set_defaults(func=cmd_estimate)
