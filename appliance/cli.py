"""The ``boomstate`` command."""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

from appliance import __version__
from appliance.errors import BoomstateError


def _positive(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (x > 0 and math.isfinite(x)):
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return x


def _nonneg(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (x >= 0 and math.isfinite(x)):
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return x


def _count(text: str) -> int:
    try:
        return int(float(text)) if float(text).is_integer() else int(text)
    except (ValueError, OverflowError):
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None


def _seed(text: str) -> int:
    try:
        x = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if not 0 <= x < 2**64:
        raise argparse.ArgumentTypeError(f"must be in [0, 2^64), got {text}")
    return x


def _probability(text: str) -> float:
    x = _nonneg(text)
    if x >= 1:
        raise argparse.ArgumentTypeError(f"must be in [0, 1), got {text}")
    return x


def _config_flags(ap: argparse.ArgumentParser) -> None:
    """--SECTION-KEY for every configuration option (appliance.config.OPTIONS)."""
    from appliance.config import OPTIONS, flag_name

    g = ap.add_argument_group("every configuration option (overrides the file)")
    for section, key, _typ, default, _check, text in OPTIONS:
        g.add_argument(flag_name(section, key), dest=f"{section}_{key}", metavar="V",
                       help=f"{text} (default {default!r})")


def _twin_args(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--duration", type=_positive, default=40.0, help="seconds (default 40)")
    ap.add_argument("--seed", type=int, default=1, help="random seed of the sensor models")
    ap.add_argument("--payload-kg", type=_nonneg, default=0.0, help="mass at the jib tip")
    ap.add_argument("--noise-scale", type=_nonneg, default=1.0, help="scale of sensor noise")
    ap.add_argument("--bias-scale", type=_nonneg, default=1.0,
                    help="scale of the per-run sensor biases (0: off)")
    ap.add_argument("--dropout", type=_nonneg, default=0.0,
                    help="probability that a channel is absent in a sample")
    ap.add_argument("--spool-lag", action="store_true", help="first-order valve spool lag")
    ap.add_argument("--params", type=Path, help="crane parameter file (default: shipped)")


def _settings(a: argparse.Namespace):
    from drivers.twin import TwinSettings

    return TwinSettings(seed=a.seed, duration_s=a.duration, payload_kg=a.payload_kg,
                        noise_scale=a.noise_scale, bias_scale=a.bias_scale, dropout=a.dropout,
                        spool_lag=a.spool_lag)


def cmd_sim(a: argparse.Namespace) -> int:
    if sum(x is not None for x in (a.out, a.udp, a.can)) != 1:
        raise BoomstateError("sim: give exactly one of --out FILE, --udp HOST:PORT, "
                             "--can INTERFACE:CHANNEL")
    if a.out is None:
        return _sim_live(a)
    from appliance.files import save
    from appliance.simulation import simulated_recording
    from observers.params import load_params

    t0 = time.perf_counter()
    rec = simulated_recording(_settings(a), load_params(a.params))
    t1 = time.perf_counter()
    save(a.out, rec)
    t2 = time.perf_counter()
    print(f"{a.out}: {rec.sensors.shape[0]} samples, {a.duration:g} s, seed {a.seed} "
          f"(simulated in {t1 - t0:.2f} s, written in {t2 - t1:.2f} s, "
          f"{Path(a.out).stat().st_size / 1e6:.1f} MB)")
    return 0


def _sim_live(a: argparse.Namespace) -> int:
    """Play the twin in real time into a running appliance, over UDP or CAN."""
    import dataclasses

    from appliance.player import LinkFaults, Player

    faults = LinkFaults(loss=a.loss, reorder=a.reorder, duplicate=a.duplicate,
                        delay_ms=a.delay_ms)
    settings = dataclasses.replace(_settings(a), duration_s=40.0, rate_hz=a.rate)
    if a.udp is not None:
        from appliance.player import udp_sender

        send, close, where = udp_sender(a.udp, single_float=not a.double)
    else:
        from drivers.can import can_sender

        if a.batch != 1:
            raise BoomstateError("sim --can: CAN sends one cycle at a time (no --batch)")
        if a.can.startswith("virtual:"):
            raise BoomstateError("sim --can: python-can's virtual bus reaches only its own "
                                 "process; use a socketcan device (e.g. vcan0), or "
                                 "`boomstate bench --live --path can`")
        send, close, where = can_sender(a.can, a.rate)
    player = Player(settings, send, a.batch, faults)
    print(f"boomstate sim: the twin at {a.rate:g} Hz -> {where}, batches of {a.batch}, "
          f"for {a.duration:g} s (Ctrl-C stops)", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    try:
        player.play(a.duration)
    except KeyboardInterrupt:
        pass
    finally:
        close()
    print(f"sent {player.sent} datagrams in {time.perf_counter() - t0:.1f} s; lost "
          f"{player.lost}, reordered {player.reordered}, duplicated {player.duplicated}",
          file=sys.stderr)
    return 0


def _overrides(a: argparse.Namespace) -> dict:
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


def cmd_run(a: argparse.Namespace) -> int:
    import logging
    import signal
    import threading

    from appliance.config import load_config
    from appliance.logs import setup_logging
    from appliance.runtime import Appliance
    from appliance.sdnotify import Notifier

    cfg = load_config(a.config, _overrides(a))
    setup_logging(logging.INFO)
    app = Appliance(cfg, Notifier())
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    app.start()
    try:
        app.run(stop)
    finally:
        app.stop()
    return 0


def cmd_info(a: argparse.Namespace) -> int:
    from appliance.files import load
    from appliance.summary import format_summary, summarise

    info = summarise(load(a.file))
    print(json.dumps(info, indent=2) if a.json else format_summary(str(a.file), info))
    return 0


def cmd_convert(a: argparse.Namespace) -> int:
    from appliance.files import load, save

    rec = load(a.input)
    save(a.output, rec)
    print(f"{a.output}: {rec.sensors.shape[0]} samples")
    return 0


def cmd_demo(a: argparse.Namespace) -> int:
    if a.report:
        return _demo_report(a)
    from appliance.demo_live import run_demo

    return run_demo(Path(a.dir) if a.dir else None, a.sensors, a.observer)


def _demo_report(a: argparse.Namespace) -> int:
    """The batch demo: simulate the cycle, record it, estimate it, report (no terminal UI)."""
    from appliance.demo import demo_report
    from appliance.estimate_cmd import format_report, run_estimate
    from appliance.files import save
    from appliance.simulation import simulated_recording
    from observers.params import load_params

    out_dir = Path(a.dir) if a.dir else Path(tempfile.mkdtemp(prefix="boomstate-demo-"))
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "demo.mcap"
    params = load_params()
    print(f"boomstate {__version__}: simulating the 40 s work cycle on the digital twin ...")
    t0 = time.perf_counter()
    rec = simulated_recording(_settings(a), params)
    save(path, rec)
    print(f"  simulated and recorded in {time.perf_counter() - t0:.2f} s: {path}\n")
    print(demo_report(rec, params))
    for sensors, label in (("gyro1,s2", "the paper's hard set: main boom rate and jib cylinder "
                                        "measured; main boom angle and jib rate estimated"),
                           ("all", "all four channels")):
        out = out_dir / f"estimate-{sensors.replace(',', '-')}.csv"
        print(f"\nEstimating with the UKF, {label} ...")
        print(format_report(str(path), run_estimate(path, sensors, out)))
        print(f"  estimates written to {out}")
    return 0


def cmd_tui(a: argparse.Namespace) -> int:
    from appliance.config import default_socket
    from tui.app import BoomstateTui

    BoomstateTui(a.socket or default_socket()).run()
    return 0


def cmd_estimate(a: argparse.Namespace) -> int:
    from appliance.estimate_cmd import format_report, run_estimate

    r = run_estimate(a.input, a.sensors, a.out, a.params, a.tuning, a.observer, a.particles,
                     a.seed, a.backend)
    print(json.dumps(r) if a.json else format_report(str(a.input), r))
    return 0


def cmd_bench(a: argparse.Namespace) -> int:
    if a.live:
        return _bench_live(a)
    if a.gpu:
        from appliance.bench import REFERENCE
        from appliance.bench_gpu import bench_gpu, format_gpu

        r = bench_gpu(a.recording or REFERENCE, a.sensors, build=not a.no_build)
        print(json.dumps(r, indent=2) if a.json else format_gpu(r))
        return 0 if r["parity"]["ok"] else 1
    from appliance.bench import REFERENCE, bench_ukf, format_bench

    r = bench_ukf(a.recording or REFERENCE, a.sensors, a.repeats, pf=not a.no_pf)
    print(json.dumps(r, indent=2) if a.json else format_bench(r))
    return 0


def cmd_check_config(a: argparse.Namespace) -> int:
    """Validate a configuration file (exit 2 naming the key); --warm also builds what it
    names: the observer (compiling its kernels into the cache), the CAN layout."""
    from appliance.config import load_config

    cfg = load_config(a.file)
    src = cfg["input.udp"] and f"udp {cfg['input.udp']}" or f"can {cfg['input.can']}"
    print(f"{a.file}: valid: {src}, observer {cfg['observer.kind']}, sensors "
          f"{cfg['observer.sensors']}, recording "
          f"{cfg['record.dir'] or 'off'}, control socket {cfg['control.socket']}")
    if a.warm:
        from appliance.estimate_cmd import make_observer, warm_up

        t0 = time.perf_counter()
        kind = cfg["observer.kind"]
        pf = kind == "pf"
        obs = make_observer(kind, cfg["observer.params"] or None, cfg["observer.tuning"] or None,
                            cfg["observer.particles"] if pf else None,
                            cfg["observer.seed"] if pf else None,
                            cfg["observer.backend"] if pf else None)
        warm_up(obs)
        if cfg["input.can"]:
            from drivers.can_layout import load_layout

            load_layout(cfg["input.dbc"] or None)
        print(f"  observer built and its kernels cached in {time.perf_counter() - t0:.1f} s")
    return 0


def cmd_status(a: argparse.Namespace) -> int:
    """One snapshot of a running appliance, read over its control socket."""
    from appliance.config import default_socket
    from appliance.framing import ControlClient

    path = a.socket or default_socket()
    try:
        c = ControlClient(path)
    except OSError as e:
        raise BoomstateError(f"no appliance at {path}: {e.strerror}") from None
    try:
        snap = c.request("snapshot")["snapshot"]
    finally:
        c.close()
    if a.json:
        print(json.dumps(snap, indent=2))
        return 0
    st, sd, t = snap["state"], snap["sigma"], snap["timing"]
    on = [k for k, v in snap["sensors"].items() if v]
    print(f"{snap['source']} -> {snap['observer']['observer']}, sensors "
          f"{','.join(on) or 'none'}; {snap['rates']['input_rate_hz']:.0f} Hz in, latency p99 "
          f"{t['latency_p99_us'] or float('nan'):.0f} us, {t['deadline_misses']} late steps")
    for k in st:
        v, e = st[k], sd[k]
        print(f"  {k:7s} {v if v is not None else float('nan'):+.5f} +- "
              f"{e if e is not None else float('nan'):.5f}")
    rec = snap["recording"]
    print(f"  recording: {rec.get('file') or 'off'}"
          + (f" ({rec['bytes'] / 1e6:.1f} MB)" if rec.get("recording") else ""))
    print(f"  health: {'ok' if snap['health']['healthy'] else snap['health']['reason']}")
    return 0


def cmd_replay(a: argparse.Namespace) -> int:
    import dataclasses

    from appliance.replay import ReplayOptions, format_replay, replay

    try:
        speed = math.inf if a.speed == "max" else _positive(a.speed)
    except argparse.ArgumentTypeError as e:
        raise BoomstateError(f"--speed: {e} (a factor such as 1 or 10, or max)") from None
    if a.observer != "pf" and (a.particles is not None or a.seed is not None
                               or a.backend is not None):
        raise BoomstateError("--particles, --seed and --backend choose a particle filter: "
                             "give --observer pf with them")
    opts = ReplayOptions(speed=speed, observer=a.observer, particles=a.particles, seed=a.seed,
                         backend=a.backend, sensors=a.sensors, t_from=a.t_from, t_to=a.t_to)
    if a.tui:
        from appliance.replay import replay_with_tui

        return replay_with_tui(a.recording, dataclasses.replace(
            opts, speed=1.0 if a.speed == "max" else speed))
    r = replay(a.recording, opts)
    if a.out is not None:
        from appliance.replay import write_estimates

        write_estimates(a.out, r)
    r.pop("estimates")
    print(json.dumps(r, indent=2) if a.json else format_replay(r))
    return 0 if r.get("compare", {}).get("identical", True) else 1


def _bench_live(a: argparse.Namespace) -> int:
    from appliance.bench_live import bench_live_can, bench_live_udp, format_live

    runs = [("udp", "ukf"), ("can", "ukf"), ("slcan", "ukf"), ("udp", "pf")] \
        if a.path == "all" else [(a.path, a.observer)]
    results = []
    print(f"boomstate bench --live: the twin at 1 kHz into the appliance, {a.duration:g} s each, "
          "recording on", file=sys.stderr)
    for path, observer in runs:
        r = (bench_live_udp(a.duration, observer, a.particles, a.batch) if path == "udp"
             else bench_live_can(a.duration, observer, a.particles,
                                 "virtual" if path == "can" else "slcan"))
        results.append(r)
        if not a.json:
            print(format_live(r), flush=True)
    if a.json:
        print(json.dumps(results, indent=2))
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="boomstate",
                                 description="Virtual sensors for a hydraulic log crane.")
    ap.add_argument("--version", action="version", version=f"boomstate {__version__}")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    sp = sub.add_parser("sim", help="simulate the work cycle: into a file, or live over "
                                    "UDP or CAN")
    _twin_args(sp)
    sp.add_argument("--out", type=Path, help="FILE.mcap or FILE.csv")
    sp.add_argument("--udp", metavar="HOST:PORT", help="play in real time to an appliance")
    sp.add_argument("--can", metavar="INTERFACE:CHANNEL", help="play in real time on a CAN bus")
    sp.add_argument("--rate", type=_positive, default=1000.0, help="samples per second")
    sp.add_argument("--batch", type=int, default=1, choices=range(1, 65), metavar="K",
                    help="samples per datagram, 1..64 (default 1)")
    sp.add_argument("--loss", type=_probability, default=0.0, help="datagram loss probability")
    sp.add_argument("--reorder", type=_probability, default=0.0,
                    help="probability a datagram arrives after the next one")
    sp.add_argument("--duplicate", type=_probability, default=0.0,
                    help="probability a datagram arrives twice")
    sp.add_argument("--delay-ms", type=_nonneg, default=0.0,
                    help="delay each datagram by a random 0..D ms")
    sp.add_argument("--double", action="store_true",
                    help="send 64-bit floats (default 32-bit: more than the sensors resolve)")
    sp.set_defaults(func=cmd_sim)

    sp = sub.add_parser("run", help="run the appliance: sensors in, estimates out, recording")
    sp.add_argument("--config", type=Path, help="TOML configuration file")
    sp.add_argument("--udp", metavar="HOST:PORT", help="receive sensor datagrams here")
    sp.add_argument("--can", metavar="INTERFACE:CHANNEL", help="read CAN frames from here")
    sp.add_argument("--observer", choices=["ukf", "pf"])
    sp.add_argument("--particles", type=_count)
    sp.add_argument("--sensors", help="measured channels, e.g. all, gyro1,s2")
    sp.add_argument("--record", metavar="DIR", help="record into this folder")
    sp.add_argument("--socket", metavar="PATH", help="control socket path")
    _config_flags(sp)
    sp.set_defaults(func=cmd_run)

    sp = sub.add_parser("info", help="what a recording holds")
    sp.add_argument("file", type=Path)
    sp.add_argument("--json", action="store_true", help="print one JSON object")
    sp.set_defaults(func=cmd_info)

    sp = sub.add_parser("convert", help="convert a recording between MCAP and CSV")
    sp.add_argument("input", type=Path)
    sp.add_argument("output", type=Path)
    sp.set_defaults(func=cmd_convert)

    sp = sub.add_parser("estimate", help="estimate the states over a recording")
    sp.add_argument("input", type=Path, help="recording, .mcap or .csv")
    sp.add_argument("--observer", choices=["ukf", "pf"], default="ukf",
                    help="ukf (default) or pf, the particle filter")
    sp.add_argument("--particles", type=_count, help="particle filter: N (default 1024)")
    sp.add_argument("--seed", type=_seed, help="particle filter: random seed (default 0)")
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

    sp = sub.add_parser("check-config", help="validate a configuration file")
    sp.add_argument("file", type=Path)
    sp.add_argument("--warm", action="store_true",
                    help="also build the observer, compiling its kernels into the cache")
    sp.set_defaults(func=cmd_check_config)

    sp = sub.add_parser("status", help="what a running appliance is doing")
    sp.add_argument("--socket", metavar="PATH", help="control socket (default: per user)")
    sp.add_argument("--json", action="store_true", help="the whole snapshot as JSON")
    sp.set_defaults(func=cmd_status)

    sp = sub.add_parser("bench", help="time the observers, against filterpy")
    sp.add_argument("--json", action="store_true", help="print one JSON object")
    sp.add_argument("--recording", type=Path, help="default: recordings/cycle-40s.mcap")
    sp.add_argument("--sensors", default="gyro1,s2")
    sp.add_argument("--repeats", type=int, default=7, choices=range(1, 1001),
                    metavar="N", help="repeats per timing (default 7)")
    sp.add_argument("--no-pf", action="store_true", help="leave out the particle filter rows")
    sp.add_argument("--live", action="store_true",
                    help="the live appliance: twin -> UDP/CAN -> appliance, with recording")
    sp.add_argument("--gpu", action="store_true",
                    help="the device check of the CUDA particle filter: build, parity with "
                         "the CPU filter, timings (needs nvcc and an NVIDIA GPU)")
    sp.add_argument("--no-build", action="store_true",
                    help="--gpu: use the library as built (no make)")
    sp.add_argument("--path", choices=["all", "udp", "can", "slcan"], default="all",
                    help="--live: which runs (default all: UDP, CAN on the virtual bus and on "
                         "slcan over a pseudo-terminal with the UKF, UDP with the PF)")
    sp.add_argument("--observer", choices=["ukf", "pf"], default="ukf",
                    help="--live with --path udp|can: the observer")
    sp.add_argument("--particles", type=_count, default=1024, help="--live: PF particles")
    sp.add_argument("--batch", type=int, default=1, choices=range(1, 65), metavar="K",
                    help="--live: samples per datagram")
    sp.add_argument("--duration", type=_positive, default=60.0,
                    help="--live: seconds per run (default 60)")
    sp.set_defaults(func=cmd_bench)

    sp = sub.add_parser("demo", help="the twin, the appliance and the terminal UI, together")
    _twin_args(sp)
    sp.add_argument("--dir", help="where to keep the recording (default: a temporary folder)")
    sp.add_argument("--sensors", default="gyro1,s2", help="measured channels at the start")
    sp.add_argument("--observer", choices=["ukf", "pf"], default="ukf")
    sp.add_argument("--report", action="store_true",
                    help="no UI: simulate the cycle, record, estimate and report")
    sp.set_defaults(func=cmd_demo)

    sp = sub.add_parser("replay", help="feed a recording through the live code path again")
    sp.add_argument("recording", type=Path)
    sp.add_argument("--speed", default="max", help="1 (recorded pace), 10, ... or max")
    sp.add_argument("--observer", choices=["ukf", "pf"], help="default: as recorded")
    sp.add_argument("--particles", type=_count)
    sp.add_argument("--seed", type=_seed)
    sp.add_argument("--backend", choices=["auto", "cpu", "serial", "parallel", "cuda"],
                    help="the particle filter's (default: as configured; auto = the GPU "
                         "where there is one)")
    sp.add_argument("--sensors", help="default: as recorded, with its toggles")
    sp.add_argument("--from", dest="t_from", type=_nonneg, help="seconds from the start")
    sp.add_argument("--to", dest="t_to", type=_nonneg, help="seconds from the start")
    sp.add_argument("--out", type=Path, help="write the estimates: OUT.csv or OUT.mcap")
    sp.add_argument("--json", action="store_true", help="print one JSON object")
    sp.add_argument("--tui", action="store_true",
                    help="watch it in the terminal UI (space pause, . step, [ ] speed, "
                         "left/right seek)")
    sp.set_defaults(func=cmd_replay)

    sp = sub.add_parser("tui", help="the terminal UI of a running appliance")
    sp.add_argument("--socket", metavar="PATH", help="control socket (default: per user)")
    sp.set_defaults(func=cmd_tui)
    return ap


def _note_cold_cache() -> None:
    """Say so when the numba kernels must be compiled first (once per install)."""
    from observers.kernels.jit import CACHE_DIR

    cache = Path(CACHE_DIR)
    if not cache.is_dir() or not any(cache.iterdir()):
        print("boomstate: compiling the numba kernels on first use (a minute or two; "
              f"cached in {cache} for later runs) ...", file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command in ("sim", "estimate", "bench", "demo", "run"):
        _note_cold_cache()
    try:
        return args.func(args)
    except BoomstateError as e:
        print(f"boomstate: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
