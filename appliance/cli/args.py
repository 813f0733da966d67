"""Argument types and groups the commands share: checked numbers, the twin's options, and
every configuration option as a flag."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from appliance.core.errors import BoomstateError

OBSERVER_KINDS = ("ukf", "pf")


def observer_kinds(text: str) -> tuple[str, ...]:
    """"ukf", "pf" or "ukf,pf" (an --observers option) as a tuple; BoomstateError otherwise."""
    kinds = tuple(o.strip() for o in text.split(",") if o.strip())
    if not kinds or set(kinds) - set(OBSERVER_KINDS):
        raise BoomstateError(f"--observers: choose from {', '.join(OBSERVER_KINDS)}, got "
                             f"{text!r}")
    return kinds


def sensor_sets(text: str | None, default: tuple[str, ...] | None) -> tuple[str, ...] | None:
    """Sensor sets separated by ';' (a --sensors / --sets option), each checked here, so that
    an unknown channel is named before any work starts; ``default`` where none is given."""
    from appliance.core.channels import parse_sensor_set

    if not text:
        return default
    sets = tuple(s.strip() for s in text.split(";") if s.strip())
    for s in sets:
        parse_sensor_set(s)
    return sets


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


def friction_pair(text: str) -> tuple[float, float]:
    """'3' or '3,1': the lift and tilt cylinders' friction scales."""
    parts = [p for p in text.split(",") if p.strip()]
    if len(parts) not in (1, 2):
        raise argparse.ArgumentTypeError(f"give LIFT or LIFT,TILT, got {text!r}")
    values = [nonneg(p) for p in parts]
    return (values[0], values[-1] if len(values) == 2 else 1.0)


def twin_args(ap: argparse.ArgumentParser) -> None:
    """The twin's settings as flags; a --condition file gives the defaults they override."""
    ap.add_argument("--condition", type=Path, metavar="FILE",
                    help="a condition file ([twin] table: payload schedule, wear, "
                         "perturbation, seed, ...); flags override its keys")
    ap.add_argument("--duration", type=positive, help="seconds (default 40)")
    ap.add_argument("--seed", type=int, help="random seed of the sensor models and the "
                                             "perturbation (default 1)")
    ap.add_argument("--payload-kg", type=nonneg, help="mass at the jib tip (default 0)")
    ap.add_argument("--payload-schedule", metavar="T:KG,...",
                    help="payload steps during the run, e.g. 8:250,30:0 (a log gripped at 8 s, "
                         "released at 30 s)")
    ap.add_argument("--friction-scale", type=friction_pair, metavar="LIFT[,TILT]",
                    help="cylinder friction against new (wear), e.g. 3,1 (default 1,1)")
    ap.add_argument("--perturb", type=nonneg, metavar="K",
                    help="draw the plant's masses, inertias and hydraulic constants K stated "
                         "uncertainties away from the observer's nominal crane (default 0)")
    ap.add_argument("--plant-seed", type=int, metavar="N",
                    help="the perturbed plant's draw, apart from the sensors' (default: "
                         "--seed): the same crane with other sensor biases and noise")
    ap.add_argument("--noise-scale", type=nonneg, help="scale of sensor noise (default 1)")
    ap.add_argument("--bias-scale", type=nonneg,
                    help="scale of the per-run sensor biases (0: off; default 1)")
    ap.add_argument("--dropout", type=nonneg,
                    help="probability that a channel is absent in a sample (default 0)")
    ap.add_argument("--spool-lag", action="store_true", default=None,
                    help="first-order valve spool lag")
    ap.add_argument("--params", type=Path, help="crane parameter file (default: shipped)")


#: twin_args' flags that a child `sim` takes as they were given (the duration aside), by their
#: keys in the namespace
TWIN_FLAGS = (("condition", "--condition"), ("seed", "--seed"), ("payload_kg", "--payload-kg"),
              ("payload_schedule", "--payload-schedule"), ("friction_scale", "--friction-scale"),
              ("perturb", "--perturb"), ("plant_seed", "--plant-seed"),
              ("noise_scale", "--noise-scale"), ("bias_scale", "--bias-scale"),
              ("dropout", "--dropout"), ("params", "--params"))


def twin_flags(a: argparse.Namespace) -> list[str]:
    """The twin's flags given on this command line (twin_args), for a child `sim` that is to
    play the same twin: files as absolute paths, numbers as they parse back to the bit."""
    out = []
    for key, flag in TWIN_FLAGS:
        v = getattr(a, key)
        if v is None:
            continue
        if isinstance(v, Path):
            v = v.resolve()
        elif key == "friction_scale":
            v = f"{v[0]!r},{v[1]!r}"
        out += [flag, str(v)]
    return out + (["--spool-lag"] if a.spool_lag else [])


def twin_settings(a: argparse.Namespace):
    """TwinSettings from the condition file (if any), then the flags given."""
    from drivers.twin.conditions import parse_schedule, read_condition
    from drivers.twin.source import TwinSettings

    values = read_condition(a.condition) if a.condition else {}
    flags = {"seed": a.seed, "duration_s": a.duration, "payload_kg": a.payload_kg,
             "friction_scale": a.friction_scale, "perturbation": a.perturb,
             "plant_seed": a.plant_seed,
             "noise_scale": a.noise_scale, "bias_scale": a.bias_scale, "dropout": a.dropout,
             "spool_lag": a.spool_lag,
             "payload_schedule": (parse_schedule(a.payload_schedule)
                                  if a.payload_schedule is not None else None)}
    values.update({k: v for k, v in flags.items() if v is not None})
    try:
        return TwinSettings(**values)
    except TypeError as e:  # a value of the wrong type in the file
        raise BoomstateError(f"{a.condition}: [twin] {e}") from None


def config_overrides(a: argparse.Namespace) -> dict:
    from appliance.config import OPTIONS, parse_flag_value

    out = {}
    for section, key, *_ in OPTIONS:
        text = getattr(a, f"{section}_{key}", None)
        if text is not None:
            out[f"{section}.{key}"] = parse_flag_value(text, section, key)
    named = {"udp": "input.udp", "can": "input.can", "observer": "observer.kind",
             "particles": "observer.particles", "sensors": "observer.sensors",
             "record": "record.dir", "socket": "control.socket",
             "foxglove": "output.foxglove"}
    for flag, name in named.items():
        v = getattr(a, flag, None)
        if v is not None:
            # a bare port serves on loopback (ssh -L to reach it from elsewhere)
            out[name] = f"127.0.0.1:{v}" if flag == "foxglove" and v.isdigit() else v
    return out
