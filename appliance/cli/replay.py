"""``boomstate replay``: a recording fed through the live code path again."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from appliance.cli.args import count, nonneg, positive, seed
from appliance.core.errors import BoomstateError


def cmd_replay(a: argparse.Namespace) -> int:
    import dataclasses

    from appliance.core.progress import Progress
    from appliance.replay.report import format_replay
    from appliance.replay.session import ReplayOptions, replay

    try:
        speed = math.inf if a.speed == "max" else positive(a.speed)
    except argparse.ArgumentTypeError as e:
        raise BoomstateError(f"--speed: {e} (a factor such as 1 or 10, or max)") from None
    if a.observer != "pf" and (a.particles is not None or a.seed is not None
                               or a.backend is not None):
        raise BoomstateError("--particles, --seed and --backend choose a particle filter: "
                             "give --observer pf with them")
    opts = ReplayOptions(speed=speed, observer=a.observer, particles=a.particles, seed=a.seed,
                         backend=a.backend, sensors=a.sensors, t_from=a.t_from, t_to=a.t_to,
                         tuning=str(a.tuning) if a.tuning else None,
                         params=str(a.params) if a.params else None)
    if a.tui:
        from appliance.replay.tui import replay_with_tui

        return replay_with_tui(a.recording, dataclasses.replace(
            opts, speed=1.0 if a.speed == "max" else speed))
    with Progress("replay", 0, "frames", enabled=None if math.isinf(speed) and not a.json
                  else False) as bar:
        r = replay(a.recording, opts, bar.update if bar.enabled else None)
    if a.out is not None:
        from appliance.replay.report import write_estimates

        write_estimates(a.out, r)
    r.pop("estimates")
    print(json.dumps(r, indent=2) if a.json else format_replay(r))
    return 0 if r.get("compare", {}).get("identical", True) else 1


def register(sub) -> None:
    sp = sub.add_parser("replay", help="feed a recording through the live code path again")
    sp.add_argument("recording", type=Path)
    sp.add_argument("--speed", default="max", help="1 (recorded pace), 10, ... or max")
    sp.add_argument("--observer", choices=["ukf", "pf"], help="default: as recorded")
    sp.add_argument("--particles", type=count)
    sp.add_argument("--seed", type=seed)
    sp.add_argument("--backend", choices=["auto", "cpu", "serial", "parallel", "cuda"],
                    help="the particle filter's (default: as configured; auto = the GPU "
                         "where there is one)")
    sp.add_argument("--sensors", help="default: as recorded, with its toggles")
    sp.add_argument("--tuning", type=Path, help="observers.toml to run (default: as recorded)")
    sp.add_argument("--params", type=Path, help="crane parameter file to run (default: the "
                                                "crane as recorded, its tare with it)")
    sp.add_argument("--from", dest="t_from", type=nonneg, help="seconds from the start")
    sp.add_argument("--to", dest="t_to", type=nonneg, help="seconds from the start")
    sp.add_argument("--out", type=Path, help="write the estimates: OUT.csv or OUT.mcap")
    sp.add_argument("--json", action="store_true", help="print one JSON object")
    sp.add_argument("--tui", action="store_true",
                    help="watch it in the terminal UI (space pause, . step, [ ] speed, "
                         "left/right seek)")
    sp.set_defaults(func=cmd_replay)
