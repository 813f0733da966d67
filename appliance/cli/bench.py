"""``boomstate bench``: the observers against filterpy, the live appliance, the GPU check."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from appliance.cli.args import count, positive


def cmd_bench(a: argparse.Namespace) -> int:
    if a.soak:
        from appliance.bench.soak import bench_soak, format_soak

        r = bench_soak(3600.0 if a.duration is None else a.duration, observer=a.observer,
                       say=lambda line: print(line, file=sys.stderr, flush=True))
        print(json.dumps(r, indent=2) if a.json else format_soak(r))
        return 0 if r["ok"] else 1
    if a.faults:
        from appliance.bench.faults import bench_faults

        print("boomstate bench --faults: each fault against a live appliance fed at 1 kHz, "
              "recording", file=sys.stderr, flush=True)
        r = bench_faults(say=None if a.json else lambda line: print(line, flush=True))
        if a.json:
            print(json.dumps(r, indent=2, default=str))
        return 0 if r["ok"] else 1
    if a.live:
        return _bench_live(a)
    if a.gpu:
        from appliance.bench.gpu import bench_gpu, format_gpu
        from appliance.recording.reference import reference_recording

        r = bench_gpu(a.recording or reference_recording(), a.sensors, build=not a.no_build,
                      lines=a.lines)
        print(json.dumps(r, indent=2) if a.json else format_gpu(r))
        return 0 if r["parity"]["ok"] else 1
    from appliance.bench.ukf import bench_ukf, format_bench
    from appliance.recording.reference import reference_recording

    r = bench_ukf(a.recording or reference_recording(), a.sensors, a.repeats, pf=not a.no_pf)
    print(json.dumps(r, indent=2) if a.json else format_bench(r))
    return 0


def _bench_live(a: argparse.Namespace) -> int:
    a.duration = 60.0 if a.duration is None else a.duration
    from appliance.bench.live import bench_live_can, bench_live_udp, format_live

    runs = [("udp", "ukf"), ("can", "ukf"), ("slcan", "ukf"), ("udp", "pf")] \
        if a.path == "all" else [(a.path, a.observer)]
    if a.foxglove:  # the UDP path without and with a Foxglove client, one after the other
        runs = [("udp", a.observer), ("udp+foxglove", a.observer)]
    if a.tui:  # the UDP path without and with the terminal UI attached
        runs = [("udp", a.observer), ("udp+tui", a.observer)]
    results = []
    print(f"boomstate bench --live: the twin at 1 kHz into the appliance, {a.duration:g} s each, "
          "recording on", file=sys.stderr)
    for path, observer in runs:
        r = (bench_live_udp(a.duration, observer, a.particles, a.batch,
                            foxglove=path == "udp+foxglove", tui=path == "udp+tui")
             if path.startswith("udp")
             else bench_live_can(a.duration, observer, a.particles,
                                 "virtual" if path == "can" else "slcan"))
        results.append(r)
        if not a.json:
            print(format_live(r), flush=True)
    if a.json:
        print(json.dumps(results, indent=2))
    return 0


def register(sub) -> None:
    sp = sub.add_parser("bench", help="time the observers, against filterpy")
    sp.add_argument("--json", action="store_true", help="print one JSON object")
    sp.add_argument("--recording", type=Path, 
                    help="default: the reference cycle (recordings/cycle-40s.mcap)")
    sp.add_argument("--sensors", default="gyro1,s2")
    sp.add_argument("--repeats", type=int, default=7, choices=range(1, 1001),
                    metavar="N", help="repeats per timing (default 7)")
    sp.add_argument("--no-pf", action="store_true", help="leave out the particle filter rows")
    sp.add_argument("--live", action="store_true",
                    help="the live appliance: twin -> UDP/CAN -> appliance, with recording")
    sp.add_argument("--soak", action="store_true",
                    help="the live appliance for an hour (--duration to change it) at 1 kHz "
                         "over a faulty link with a fuzzing control client: crashes, samples "
                         "estimated, memory and descriptor growth")
    sp.add_argument("--faults", action="store_true",
                    help="faults injected into a live appliance, a row each: control fuzz, "
                         "forged sequences, a rejected sender's flood, 1,100 control "
                         "connections, unsigned datagrams, a deleted recording directory, a "
                         "full disk, hostile recordings")
    sp.add_argument("--gpu", action="store_true",
                    help="the device check of the CUDA particle filter: build, parity with "
                         "the CPU filter, timings (needs nvcc and an NVIDIA GPU)")
    sp.add_argument("--no-build", action="store_true",
                    help="--gpu: use the library as built (no make)")
    sp.add_argument("--lines", type=Path, metavar="FILE",
                    help="--gpu: append each part's result to FILE as a JSON line the moment "
                         "it is done (a check cut short keeps what it found)")
    sp.add_argument("--path", choices=["all", "udp", "can", "slcan"], default="all",
                    help="--live: which runs (default all: UDP, CAN on the virtual bus and on "
                         "slcan over a pseudo-terminal with the UKF, UDP with the PF)")
    sp.add_argument("--foxglove", action="store_true",
                    help="--live: the UDP path twice, without and with `run --foxglove` and a "
                         "client subscribed to every channel (needs websockets)")
    sp.add_argument("--tui", action="store_true",
                    help="--live: the UDP path twice, without and with the terminal UI "
                         "attached (headless at 120x40): its CPU share and redraw rate")
    sp.add_argument("--observer", choices=["ukf", "pf"], default="ukf",
                    help="--live with --path udp|can: the observer")
    sp.add_argument("--particles", type=count, default=1024, help="--live: PF particles")
    sp.add_argument("--batch", type=int, default=1, choices=range(1, 65), metavar="K",
                    help="--live: samples per datagram")
    sp.add_argument("--duration", type=positive, default=None,
                    help="--live: seconds per run (default 60); --soak: seconds (default 3600)")
    sp.set_defaults(func=cmd_bench)
