"""``boomstate observability``: what each sensor set can tell along a simulated run
(observers.observability: the empirical observability Gramian and its Cramer-Rao floor)."""

from __future__ import annotations

import argparse
from pathlib import Path

from appliance.cli.args import positive
from appliance.core.channels import parse_sensor_set
from appliance.core.errors import BoomstateError

STATES = ("theta1", "omega1", "theta2", "omega2")


def cmd_observability(a: argparse.Namespace) -> int:
    from appliance.evaluate.suite import SENSOR_SETS
    from appliance.recording.files import load
    from appliance.recording.reference import reference_recording
    from observers.model.params import load_params
    from observers.observability import analyse

    path = a.recording or reference_recording()
    rec = load(path)
    if rec.truth is None:
        raise BoomstateError(f"{path}: no /truth: the analysis runs along a simulated run")
    sets = tuple(s.strip() for s in a.sensors.split(";") if s.strip()) if a.sensors \
        else SENSOR_SETS
    params = load_params(a.params)
    print(f"boomstate observability: {path}, {a.window:g} s windows every {a.every:g} s; "
          "Cramer-Rao sigma with the model exact (a floor: model error adds to it),\n"
          "medians over the windows; an unknown is seen where the window shrinks its sigma "
          "below half its prior (posterior / prior in brackets)\n")
    print(f"  {'sensors':<16} {'unknowns':<10}" + "".join(f"{s:>10}" for s in STATES))
    for text in sets:
        try:
            r = analyse(rec.truth, rec.sensors, params, parse_sensor_set(text), a.window,
                        a.every)
        except ValueError as e:
            raise BoomstateError(f"{path}: {e}") from None
        print(f"  {text:<16} {'none':<10}"
              + "".join(f"{r['state_alone'][s]:10.1e}" for s in STATES))
        seen = ", ".join(f"{k} {'yes' if v else 'no'} ({r['ratio'][k]:.2g})"
                         for k, v in r["seen"].items())
        print(f"  {'':<16} {'all':<10}"
              + "".join(f"{r['with_unknowns'][s]:10.1e}" for s in STATES) + f"   {seen}")
    return 0


def register(sub) -> None:
    sp = sub.add_parser("observability", help="what each sensor set can tell: the "
                                              "observability Gramian and its Cramer-Rao floor")
    sp.add_argument("recording", type=Path, nargs="?",
                    help="a simulated recording (default: the reference)")
    sp.add_argument("--sensors", help="sensor sets separated by ';' (default: the suite's)")
    sp.add_argument("--window", type=positive, default=2.0, help="window length, s")
    sp.add_argument("--every", type=positive, default=5.0, help="a window every ..., s")
    sp.add_argument("--params", type=Path, help="crane parameter file (default: shipped)")
    sp.set_defaults(func=cmd_observability)
