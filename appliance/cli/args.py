"""Argument types and groups the commands share: checked numbers, the twin's options, and
every configuration option as a flag."""

from __future__ import annotations

import argparse
import math
from pathlib import Path


def positive(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (x > 0 and math.isfinite(x)):
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return x


def nonneg(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (x >= 0 and math.isfinite(x)):
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return x


def count(text: str) -> int:
    try:
        return int(float(text)) if float(text).is_integer() else int(text)
    except (ValueError, OverflowError):
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None


def seed(text: str) -> int:
    try:
        x = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if not 0 <= x < 2**64:
        raise argparse.ArgumentTypeError(f"must be in [0, 2^64), got {text}")
    return x


def probability(text: str) -> float:
    x = nonneg(text)
    if x >= 1:
        raise argparse.ArgumentTypeError(f"must be in [0, 1), got {text}")
    return x


def config_flags(ap: argparse.ArgumentParser) -> None:
    """--SECTION-KEY for every configuration option (appliance.config.OPTIONS)."""
    from appliance.config import OPTIONS, flag_name

    g = ap.add_argument_group("every configuration option (overrides the file)")
    for section, key, _typ, default, _check, text in OPTIONS:
        g.add_argument(flag_name(section, key), dest=f"{section}_{key}", metavar="V",
                       help=f"{text} (default {default!r})")


def twin_args(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--duration", type=positive, default=40.0, help="seconds (default 40)")
    ap.add_argument("--seed", type=int, default=1, help="random seed of the sensor models")
    ap.add_argument("--payload-kg", type=nonneg, default=0.0, help="mass at the jib tip")
    ap.add_argument("--noise-scale", type=nonneg, default=1.0, help="scale of sensor noise")
    ap.add_argument("--bias-scale", type=nonneg, default=1.0,
                    help="scale of the per-run sensor biases (0: off)")
    ap.add_argument("--dropout", type=nonneg, default=0.0,
                    help="probability that a channel is absent in a sample")
    ap.add_argument("--spool-lag", action="store_true", help="first-order valve spool lag")
    ap.add_argument("--params", type=Path, help="crane parameter file (default: shipped)")


def twin_settings(a: argparse.Namespace):
    from drivers.twin.source import TwinSettings

    return TwinSettings(seed=a.seed, duration_s=a.duration, payload_kg=a.payload_kg,
                        noise_scale=a.noise_scale, bias_scale=a.bias_scale, dropout=a.dropout,
                        spool_lag=a.spool_lag)


def config_overrides(a: argparse.Namespace) -> dict:
    from appliance.config import OPTIONS, parse_flag_value

    out = {}
    for section, key, *_ in OPTIONS:
        text = getattr(a, f"{section}_{key}", None)
        if text is not None:
            out[f"{section}.{key}"] = parse_flag_value(text, section, key)
    named = {"udp": "input.udp", "can": "input.can", "observer": "observer.kind",
             "particles": "observer.particles", "sensors": "observer.sensors",
             "record": "record.dir", "socket": "control.socket"}
    for flag, name in named.items():
        v = getattr(a, flag, None)
        if v is not None:
            out[name] = v
    return out
