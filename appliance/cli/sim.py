"""``boomstate sim``: the twin's work cycle into a file, or played live over UDP or CAN."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from appliance.cli.args import nonneg, positive, probability, twin_args, twin_settings
from appliance.core.errors import BoomstateError


def cmd_sim(a: argparse.Namespace) -> int:
    if sum(x is not None for x in (a.out, a.udp, a.can)) != 1:
        raise BoomstateError("sim: give exactly one of --out FILE, --udp HOST:PORT, "
                             "--can INTERFACE:CHANNEL")
    if a.out is None:
        return _sim_live(a)
    from appliance.recording.files import save
    from appliance.recording.simulation import simulated_recording
    from observers.model.params import load_params

    t0 = time.perf_counter()
    settings = twin_settings(a)
    rec = simulated_recording(settings, load_params(a.params))
    t1 = time.perf_counter()
    save(a.out, rec)
    t2 = time.perf_counter()
    print(f"{a.out}: {rec.sensors.shape[0]} samples, {settings.duration_s:g} s, seed "
          f"{settings.seed} "
          f"(simulated in {t1 - t0:.2f} s, written in {t2 - t1:.2f} s, "
          f"{Path(a.out).stat().st_size / 1e6:.1f} MB)")
    return 0


def _sim_live(a: argparse.Namespace) -> int:
    """Play the twin in real time into a running appliance, over UDP or CAN."""
    import dataclasses

    from appliance.replay.player import LinkFaults, Player

    faults = LinkFaults(loss=a.loss, reorder=a.reorder, duplicate=a.duplicate,
                        delay_ms=a.delay_ms)
    given = twin_settings(a)
    duration = given.duration_s  # how long to play; the twin's cycle repeats every 40 s
    settings = dataclasses.replace(given, duration_s=40.0, rate_hz=a.rate)
    if a.udp is not None:
        from appliance.replay.player import udp_sender
        from drivers.udp.auth import load_key

        key = load_key(a.key) if a.key else None
        send, close, where = udp_sender(a.udp, single_float=not a.double, key=key)
    else:
        from drivers.canbus.source import can_sender

        if a.batch != 1:
            raise BoomstateError("sim --can: CAN sends one cycle at a time (no --batch)")
        if a.can.startswith("virtual:"):
            raise BoomstateError("sim --can: python-can's virtual bus reaches only its own "
                                 "process; use a socketcan device (e.g. vcan0), or "
                                 "`boomstate bench --live --path can`")
        send, close, where = can_sender(a.can, a.rate)
    player = Player(settings, send, a.batch, faults)
    print(f"boomstate sim: the twin at {a.rate:g} Hz -> {where}, batches of {a.batch}, "
          f"for {duration:g} s (Ctrl-C stops)", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    try:
        player.play(duration)
    except KeyboardInterrupt:
        pass
    finally:
        close()
    print(f"sent {player.sent} datagrams in {time.perf_counter() - t0:.1f} s; lost "
          f"{player.lost}, reordered {player.reordered}, duplicated {player.duplicated}",
          file=sys.stderr)
    return 0


def register(sub) -> None:
    sp = sub.add_parser("sim", help="simulate the work cycle: into a file, or live over "
                                    "UDP or CAN")
    twin_args(sp)
    sp.add_argument("--out", type=Path, help="FILE.mcap or FILE.csv")
    sp.add_argument("--udp", metavar="HOST:PORT", help="play in real time to an appliance")
    sp.add_argument("--key", metavar="FILE",
                    help="--udp: sign every datagram with this key file's HMAC-SHA256")
    sp.add_argument("--can", metavar="INTERFACE:CHANNEL", help="play in real time on a CAN bus")
    sp.add_argument("--rate", type=positive, default=1000.0, help="samples per second")
    sp.add_argument("--batch", type=int, default=1, choices=range(1, 65), metavar="K",
                    help="samples per datagram, 1..64 (default 1)")
    sp.add_argument("--loss", type=probability, default=0.0, help="datagram loss probability")
    sp.add_argument("--reorder", type=probability, default=0.0,
                    help="probability a datagram arrives after the next one")
    sp.add_argument("--duplicate", type=probability, default=0.0,
                    help="probability a datagram arrives twice")
    sp.add_argument("--delay-ms", type=nonneg, default=0.0,
                    help="delay each datagram by a random 0..D ms")
    sp.add_argument("--double", action="store_true",
                    help="send 64-bit floats (default 32-bit: more than the sensors resolve)")
    sp.set_defaults(func=cmd_sim)
