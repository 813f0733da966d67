"""The appliance and its clients: ``boomstate run``, ``check-config``, ``status`` and ``tui``."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from appliance.cli.args import config_flags, config_overrides, count
from appliance.core.errors import BoomstateError
from appliance.core.messages import Snapshot


def cmd_run(a: argparse.Namespace) -> int:
    import logging
    import signal
    import threading

    from appliance.config import load_config
    from appliance.live.logs import setup_logging
    from appliance.live.runtime import Appliance
    from appliance.live.sdnotify import Notifier

    cfg = load_config(a.config, config_overrides(a))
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


def cmd_check_config(a: argparse.Namespace) -> int:
    """Validate a configuration file (exit 2 naming the key) and the parameter and tuning
    files it names; --warm also builds what it names: the observer (compiling its kernels
    into the cache), the CAN layout."""
    from appliance.config import load_config
    from observers.model.params import load_params
    from observers.tuning import load_pf_tuning, load_tuning

    cfg = load_config(a.file)
    params = load_params(cfg.observer.params or None)
    (load_pf_tuning if cfg.observer.kind == "pf" else load_tuning)(cfg.observer.tuning or None)
    src = cfg.input.udp and f"udp {cfg.input.udp}" or f"can {cfg.input.can}"
    tared = f" (tared: its jib {params.tare_kg:+.2f} kg)" if params.tare_kg else ""
    print(f"{a.file}: valid: {src}, observer {cfg.observer.kind}, sensors "
          f"{cfg.observer.sensors}, crane {params.origin}{tared}, recording "
          f"{cfg.record.dir or 'off'}, control socket {cfg.control.socket}")
    if a.warm:
        from observers.factory import make_observer, warm_up

        t0 = time.perf_counter()
        kind = cfg.observer.kind
        pf = kind == "pf"
        obs = make_observer(kind, cfg.observer.params or None, cfg.observer.tuning or None,
                            cfg.observer.particles if pf else None,
                            cfg.observer.seed if pf else None,
                            cfg.observer.backend if pf else None)
        warm_up(obs)
        if cfg.input.can:
            from drivers.canbus.layout import load_layout

            load_layout(cfg.input.dbc or None)
        print(f"  observer built and its kernels cached in {time.perf_counter() - t0:.1f} s")
    return 0


def cmd_status(a: argparse.Namespace) -> int:
    """One snapshot of a running appliance, read over its control socket."""
    from appliance.config import default_socket
    from appliance.core.framing import ControlClient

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
    try:
        s = Snapshot.from_wire(snap)
    except ValueError as e:
        raise BoomstateError(f"the appliance at {path} sent {e}") from None
    t = s.timing
    on = [k for k, v in s.sensors.items() if v]
    print(f"{s.source} -> {s.observer['observer']}, sensors "
          f"{','.join(on) or 'none'}; {s.rates['input_rate_hz']:.0f} Hz in, latency p99 "
          f"{t['latency_p99_us'] or float('nan'):.0f} us, {t['deadline_misses']} late steps")
    for k, v in s.state.items():
        e = s.sigma[k]
        print(f"  {k:7s} {v if v is not None else float('nan'):+.5f} +- "
              f"{e if e is not None else float('nan'):.5f}")
    rec = s.recording
    print(f"  recording: {rec.get('file') or 'off'}"
          + (f" ({rec['bytes'] / 1e6:.1f} MB)" if rec.get("recording") else "")
          + (f"; FAILED: {rec['failed']} (retrying)" if rec.get("failed") else ""))
    print(f"  health: {'ok' if s.health['healthy'] else s.health['reason']}")
    return 0


def cmd_tui(a: argparse.Namespace) -> int:
    from appliance.config import default_socket
    from tui.app import BoomstateTui

    BoomstateTui(a.socket or default_socket()).run()
    return 0


def register(sub) -> None:
    sp = sub.add_parser("run", help="run the appliance: sensors in, estimates out, recording")
    sp.add_argument("--config", type=Path, help="TOML configuration file")
    sp.add_argument("--udp", metavar="HOST:PORT", help="receive sensor datagrams here")
    sp.add_argument("--can", metavar="INTERFACE:CHANNEL", help="read CAN frames from here")
    sp.add_argument("--observer", choices=["ukf", "pf"])
    sp.add_argument("--particles", type=count)
    sp.add_argument("--sensors", help="measured channels, e.g. all, gyro1,s2")
    sp.add_argument("--record", metavar="DIR", help="record into this folder")
    sp.add_argument("--socket", metavar="PATH", help="control socket path")
    sp.add_argument("--foxglove", metavar="[HOST:]PORT",
                    help="serve the live channels to Foxglove over WebSocket (a bare port: on "
                         "127.0.0.1)")
    config_flags(sp)
    sp.set_defaults(func=cmd_run)

    sp = sub.add_parser("check-config", help="validate a configuration file")
    sp.add_argument("file", type=Path)
    sp.add_argument("--warm", action="store_true",
                    help="also build the observer, compiling its kernels into the cache")
    sp.set_defaults(func=cmd_check_config)

    sp = sub.add_parser("status", help="what a running appliance is doing")
    sp.add_argument("--socket", metavar="PATH", help="control socket (default: per user)")
    sp.add_argument("--json", action="store_true", help="the whole snapshot as JSON")
    sp.set_defaults(func=cmd_status)

    sp = sub.add_parser("tui", help="the terminal UI of a running appliance")
    sp.add_argument("--socket", metavar="PATH", help="control socket (default: per user)")
    sp.set_defaults(func=cmd_tui)
