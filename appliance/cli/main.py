"""The ``boomstate`` command: the parser, assembled from one module per command, and the
dispatch that turns a BoomstateError into exit code 2."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from appliance import __version__
from appliance.cli import (
    bench,
    demo,
    estimate,
    evaluate,
    fleet,
    observability,
    recordings,
    replay,
    run,
    sim,
    tare,
    warm,
)
from appliance.core.errors import BoomstateError

#: the commands, in the order ``boomstate --help`` lists them
COMMANDS = (sim, run, recordings, estimate, tare, evaluate, fleet, observability, bench, demo,
            replay, warm)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="boomstate",
                                 description="Virtual sensors for a hydraulic log crane.")
    ap.add_argument("--version", action="version", version=f"boomstate {__version__}")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in COMMANDS:
        module.register(sub)
    return ap


def _note_cold_cache() -> None:
    """Say so when the numba kernels must be compiled first (once per install)."""
    from appliance.core.jit import CACHE_DIR

    cache = Path(CACHE_DIR)
    if not cache.is_dir() or not any(cache.iterdir()):
        print("boomstate: compiling the numba kernels on first use (a minute or two; "
              f"cached in {cache} for later runs) ...", file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command in ("sim", "estimate", "tare", "evaluate", "bench", "demo", "run"):
        _note_cold_cache()
    try:
        return args.func(args)
    except BoomstateError as e:
        print(f"boomstate: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
