"""``boomstate info`` and ``convert``: what a recording holds, and MCAP <-> CSV."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def cmd_info(a: argparse.Namespace) -> int:
    from appliance.recording.files import load
    from appliance.recording.summary import format_summary, summarise

    info = summarise(load(a.file))
    print(json.dumps(info, indent=2) if a.json else format_summary(str(a.file), info))
    return 0


def cmd_convert(a: argparse.Namespace) -> int:
    from appliance.recording.files import load, save

    rec = load(a.input)
    save(a.output, rec)
    print(f"{a.output}: {rec.sensors.shape[0]} samples")
    return 0


def register(sub) -> None:
    sp = sub.add_parser("info", help="what a recording holds")
    sp.add_argument("file", type=Path)
    sp.add_argument("--json", action="store_true", help="print one JSON object")
    sp.set_defaults(func=cmd_info)

    sp = sub.add_parser("convert", help="convert a recording between MCAP and CSV")
    sp.add_argument("input", type=Path)
    sp.add_argument("output", type=Path)
    sp.set_defaults(func=cmd_convert)
