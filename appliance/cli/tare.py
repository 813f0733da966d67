"""``boomstate tare``: the crane's tare from a recording of a work cycle with the grapple empty
(appliance.tare), printed, and written into a parameter file with ``--write``."""

from __future__ import annotations

import argparse
import datetime
import json
from pathlib import Path


def format_tare(name: str, t, jib_kg: float, written: Path | None) -> str:
    """The report; jib_kg: the jib's mass in the parameter file (bodies.jib_mass)."""
    lines = [f"boomstate tare: ukf on {name}, sensors {t.sensors}, {t.seconds:.1f} s read from "
             "3 s after the start",
             f"  the empty crane reads {t.reading_kg:.1f} kg at the tip"
             + (f" (with its tare before, {t.previous_kg:+.2f} kg)" if t.previous_kg else ""),
             f"  tare {t.tare_kg:+.2f} kg: the jib {jib_kg + t.tare_kg:.2f} kg against its "
             f"model's {jib_kg:.2f}; tared, the cycle reads {t.residual_kg:.2f} kg (10-90 %: "
             f"{t.p10_kg:.1f} to {t.p90_kg:.1f} kg; the filter's sigma {t.sigma_kg:.1f} kg; "
             f"{t.passes} pass{'es' if t.passes > 1 else ''})"]
    if written is not None:
        lines.append(f"  written to {written} as [calibration] jib_mass_offset; the appliance "
                     f"takes it with [observer] params = \"{written}\"")
    else:
        lines.append(f"  to keep it: --write FILE, or add to the parameter file:\n"
                     f"  [calibration]\n  jib_mass_offset = {{ value = {t.tare_kg:.2f}, "
                     "unit = \"kg\", source = \"boomstate tare\" }")
    return "\n".join(lines)


def cmd_tare(a: argparse.Namespace) -> int:
    from appliance.recording.files import load
    from appliance.tare import measure_tare, write_tare
    from observers.model.params import load_params

    params = load_params(a.params)
    t = measure_tare(load(a.input).sensors, params, a.tuning)
    if a.write is not None:
        day = datetime.date.today().isoformat()
        write_tare(a.params, a.write, t, f"boomstate tare {a.input.name}, {day}: "
                   f"{t.reading_kg:.2f} kg read over {t.seconds:.0f} s with {t.sensors}")
    print(json.dumps(t.as_dict()) if a.json
          else format_tare(str(a.input), t, params["bodies.jib_mass"], a.write))
    return 0


def register(sub) -> None:
    sp = sub.add_parser("tare", help="the crane's tare from a recording with the grapple empty")
    sp.add_argument("input", type=Path, help="recording (.mcap or .csv) of a work cycle, the "
                                             "grapple empty, both cylinder positions measured")
    sp.add_argument("--params", type=Path, help="crane parameter file (default: shipped); its "
                                                "tare, if any, is in the model while reading")
    sp.add_argument("--tuning", type=Path, help="observer tuning file (default: shipped)")
    sp.add_argument("--write", type=Path, metavar="FILE",
                    help="write the parameter file with the new tare to FILE (it may be "
                         "--params itself)")
    sp.add_argument("--json", action="store_true", help="print one JSON object")
    sp.set_defaults(func=cmd_tare)
