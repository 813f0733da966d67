"""The running appliance: wiring, start order, snapshots, commands and a clean stop.

Start order: recorder, observer (compiled and warmed up), estimation loop, control socket,
estimate output, and the source last, so the first datagram finds everything in place. Stop
order is the reverse: the source stops first, the loop steps what is in the ring and hands on
its blocks, and the recorder finishes the file.
"""

from __future__ import annotations

import gc
import logging
import math
import sys
import threading
import time
from concurrent.futures import Future

from appliance.config import Config
from appliance.core.channels import (
    CHANNELS,
    MEASUREMENT_CHANNELS,
    PRESSURE_CHANNELS,
    STATE_NAMES,
    format_sensor_set,
    parse_sensor_set,
)
from appliance.core.errors import BoomstateError
from appliance.core.messages import (
    Command,
    Record,
    ReplayControl,
    Reset,
    SetObserver,
    SetSensors,
    Snapshot,
    Status,
    decode_command,
    encode_command,
)
from appliance.core.ratelimit import TokenBucket
from appliance.core.ring import SampleRing
from appliance.live.control import ControlServer
from appliance.live.loop import EstimationLoop, LoopSettings
from appliance.live.loop_commands import RestartFilter, UseObserver, UseSensors
from appliance.live.output import EstimateSender, derived_outputs, pose_points
from appliance.live.sdnotify import Notifier
from appliance.live.service import BadInputLog, Watchdog, status_line
from appliance.live.sources import make_source
from appliance.recording.recorder import Recorder
from appliance.recording.scene import CraneScene, Geometry, crane_lines
from drivers.udp.source import parse_address
from observers.factory import make_observer, warm_up
from observers.model.geometry import lift_angle, tilt_angle
from observers.model.params import load_params
from observers.protocol import FLAG_MISMATCH

log = logging.getLogger("boomstate")


#: commands that change what the loop does (each may restart the filter): at most this many a
#: second over all clients, in bursts of CHANGES_BURST (a person toggling sensors makes a few;
#: a fuzzing client's resets, 18 a second, held the loop up for 0.5 s of every second)
CHANGES_PER_S, CHANGES_BURST = 5.0, 20.0
CHANGES = (SetSensors, SetObserver, Reset, Record)


def _path(text: str):
    return text or None


class Appliance:
    """Everything `boomstate run` runs, built from one Config."""

    def __init__(self, cfg: Config, notifier: Notifier | None = None, source_factory=None):
        """``source_factory(ring)``: a source other than the configured one (a replay)."""
        self.cfg = cfg
        self.notifier = notifier or Notifier({})
        self.params_path = _path(cfg.observer.params)
        self.tuning_path = _path(cfg.observer.tuning)
        params = load_params(self.params_path)
        self.p = params.vector()
        self.geometry = Geometry.of(params)
        self._building: Future | None = None  # set_observer's build, while it runs
        self._building_lock = threading.Lock()
        self._changes = TokenBucket(CHANGES_PER_S, CHANGES_BURST)
        self.ring = SampleRing(cfg.input.ring)
        self.recorder = None
        if cfg.record.dir:
            # the crane as the observer knows it, its tare with it: a recording says what it
            # was estimated with even where the parameter file has changed since
            self.recorder = Recorder(cfg.record.dir, {"config": cfg.as_metadata(),
                                                      "observer_crane": params.as_metadata()},
                                     rotate_s=cfg.record.rotate_minutes * 60,
                                     rotate_bytes=cfg.record.rotate_mb * 1e6,
                                     flush_s=cfg.record.flush_s, fsync=cfg.record.fsync,
                                     scene=CraneScene(params))
        self.observer = self.build_observer(cfg.observer.kind, cfg.observer.particles,
                                            cfg.observer.seed, cfg.observer.backend)
        self.source = (source_factory(self.ring) if source_factory
                       else make_source(cfg, self.ring, self.recorder))
        settings = LoopSettings.from_config(cfg)
        self.view = None
        if cfg.output.foxglove:
            from appliance.live.foxglove_view import FoxgloveView

            host, port = parse_address(cfg.output.foxglove)
            self.view = FoxgloveView(host, port, self.params_path, cfg.output.foxglove_rate_hz)
        self.sender = None
        if cfg.output.udp:
            host, port = parse_address(cfg.output.udp)
            self.sender = EstimateSender(host, port, self.p, cfg.output.rate_hz)
        self.watchdog = Watchdog(self.notifier, cfg.input.rate_hz,
                                 cfg.watchdog.require_input_s, cfg.watchdog.max_backlog_ms)
        self.loop = EstimationLoop(self.ring, self.source.counters, self.observer,
                                   parse_sensor_set(cfg.observer.sensors), settings,
                                   sink=self._sink(),
                                   on_estimate=self.sender,
                                   pump=self.source if self.source.pumped else None,
                                   watchdog=self.watchdog)
        self.bad_input = BadInputLog(self.source, self.counters)
        self.control = ControlServer(cfg.control.socket, self.snapshot, self.command,
                                     cfg.control.max_snapshot_hz)
        self.started_ns = time.monotonic_ns()
        self.rates = {"input_rate_hz": 0.0, "estimate_rate_hz": 0.0, "realtime_factor": 0.0}
        self._last = (time.monotonic_ns(), 0, 0, 0)
        self.stopping = threading.Event()

    def _sink(self):
        """Where the loop's blocks and events go: the recorder, the Foxglove view, both."""
        sinks = [s.put for s in (self.recorder, self.view) if s is not None]
        if len(sinks) < 2:
            return sinks[0] if sinks else None

        def both(kind, payload):
            for put in sinks:
                put(kind, payload)
        return both

    def build_observer(self, kind: str, particles=None, seed=None, backend=None):
        if kind == "ukf":
            particles = seed = backend = None
        obs = make_observer(kind, self.params_path, self.tuning_path, particles, seed, backend)
        warm_up(obs)
        return obs

    # ---- life cycle -------------------------------------------------------------------

    def start(self) -> None:
        sys.setswitchinterval(2e-4)  # a waiting loop thread gets the GIL within 0.2 ms
        # everything built so far (numba, the observer, the model) lives as long as the
        # process: keep it out of the collector, whose full passes would otherwise walk
        # hundreds of thousands of objects and stall the loop for milliseconds
        gc.collect()
        gc.freeze()
        if self.recorder:
            self.recorder.start(recording=self.cfg.record.enabled)
            self.event({"event": "start", "observer": self.observer.describe(),
                        "sensors": self.cfg.observer.sensors})
        if self.view:
            self.view.start()
        self.loop.start()
        self.control.start()
        if self.loop.pump is None:
            self.source.start()  # a source the loop does not read itself has its own thread
        self._supervise()
        # sockets bound, kernels loaded and warmed up, the loop waiting: a sample sent now is
        # estimated
        self.notifier.notify("READY=1", f"STATUS=waiting for samples on {self.source.name}")
        tare = self.observer.params.tare_kg
        log.info("ready: %s -> %s, sensors %s, crane %s%s, control socket %s",
                 self.source.name, self.observer.describe()["observer"],
                 self.cfg.observer.sensors, self.observer.params.origin,
                 f" (tared: its jib {tare:+.2f} kg)" if tare else "", self.cfg.control.socket)

    def _supervise(self) -> None:
        """The threads the watchdog checks are alive (the loop's own is checked by the pings
        coming at all: the watchdog runs on it)."""
        w = self.watchdog.threads
        w.append(("control", self.control.alive))
        if self.loop.pump is None:
            w.append((f"{self.source.kind} source", self.source.alive))
        if self.recorder:
            w.append(("recorder", self.recorder.alive))

    def stop(self) -> None:
        self.notifier.notify("STOPPING=1")
        self.stopping.set()
        if self.loop.pump is None:
            self.source.close()
            self.loop.stop()
        else:  # the loop reads this source on its own thread: stop it before closing it
            self.loop.stop()
            self.source.close()
        self.control.close()
        if self.sender:
            self.sender.close()
        self.event({"event": "stop"})
        if self.recorder:
            self.recorder.stop()
        if self.view:
            self.view.stop()
        log.info("stopped after %d samples", self.loop.stats["processed"])

    def run(self, stop: threading.Event) -> None:
        """Housekeeping once a second until ``stop`` is set: rates and diagnostics."""
        while not stop.wait(1.0):
            self.housekeeping()

    def housekeeping(self) -> dict:
        now = time.monotonic_ns()
        t0, s0, e0, st0 = self._last
        samples, steps = self.source.counters["samples"], self.loop.stats["processed"]
        span = max(now - t0, 1)
        sensor_span = self.loop.t_ns - st0 if st0 else 0
        self.rates = {"input_rate_hz": (samples - s0) * 1e9 / span,
                      "estimate_rate_hz": (steps - e0) * 1e9 / span,
                      "realtime_factor": sensor_span / span}
        self._last = (now, samples, steps, self.loop.t_ns)
        d = self.diagnostics()
        if self.recorder:
            self.recorder.diagnostics(d)
        if self.view:
            self.view.diagnostics(d)
        self.bad_input.update(now / 1e9)
        self.notifier.notify(f"STATUS={status_line(self)}")
        if not self.watchdog.healthy:
            log.warning("not healthy: %s", self.watchdog.reason)
        return d

    def event(self, e: dict) -> None:
        if self.recorder:
            self.recorder.put("event", e)
        if self.view:
            self.view.put("event", e)

    # ---- what clients see -------------------------------------------------------------

    def diagnostics(self) -> dict:
        return {"rates": self.rates, "timing": self.loop.times.summary(),
                "counters": self.counters(), "loop": dict(self.loop.stats),
                "backlog": len(self.ring) + len(self.loop.heap),
                "ring_pushed": self.ring.head, "ring_overflows": self.ring.overflows}

    def counters(self) -> dict[str, int]:
        """The source's counters, with the loop's late samples added to its late frames (each
        counted on its own thread)."""
        c = dict(self.source.counters)
        c["late"] += self.loop.stats["late"]
        return c

    def snapshot(self) -> Snapshot:
        lp = self.loop.view()  # one step's estimate, whole, while the loop runs on
        z, u, x = lp.z, lp.u, lp.x
        th1 = float(lift_angle(z[0], self.p)) if math.isfinite(z[0]) else math.nan
        th2 = float(tilt_angle(z[1], self.p)) if math.isfinite(z[1]) else math.nan
        om2 = z[3] - z[2] if math.isfinite(z[2]) and math.isfinite(z[3]) else math.nan
        d = self.diagnostics()
        return Snapshot(
            wall_ns=time.time_ns(), uptime_s=(time.monotonic_ns() - self.started_ns) / 1e9,
            t_ns=lp.t_ns, seq=lp.seq, started=lp.started,
            state=_by_name(STATE_NAMES, x), sigma=_by_name(STATE_NAMES, lp.sigma),
            nis=_float(lp.nis), flags=lp.flags,
            measured=_by_name(MEASUREMENT_CHANNELS, z),
            measured_state=_by_name(STATE_NAMES, [th1, z[2], th2, om2]),
            pressures=_by_name(PRESSURE_CHANNELS, u),
            derived={k: _float(v) for k, v in derived_outputs(x, u, self.p).items()},
            pose={"estimate": pose_points(float(x[0]), float(x[2]), self.p),
                  "measured": pose_points(th1, th2, self.p),
                  "estimate_parts": crane_lines(float(x[0]), float(x[2]), self.geometry),
                  "measured_parts": crane_lines(th1, th2, self.geometry)},
            sensors={c: bool(b) for c, b in zip(MEASUREMENT_CHANNELS, lp.mask, strict=True)},
            stale=[c for c, s in zip(CHANNELS, lp.stale, strict=True) if s],
            observer=lp.observer.describe(), observer_health=lp.observer.counters(),
            source=self.source.name, **d,
            recording=(self.recorder.state() if self.recorder
                       else {"recording": False, "configured": False}),
            health={"healthy": self.watchdog.healthy, "reason": self.watchdog.reason,
                    "watchdog_pings": self.watchdog.pings},
            replay=self.source.state(),
            unknowns={k: [v, sg] for k, (v, sg) in lp.observer.augmented().items()},
            mismatch=bool(lp.flags & FLAG_MISMATCH),
            seen={c: int(n) for c, n in zip(CHANNELS, lp.seen, strict=True)})

    def command(self, m: dict) -> dict | Future:
        """A control-socket command map (appliance.core.messages; README, "Control socket"):
        decoded, carried out, and recorded as an event with its outcome; returns the reply's
        fields, or a Future of them for set_observer (built and compiled on a thread of its
        own: with a cold kernel cache that takes minutes, and the control socket serves on).
        Raises ValueError for a bad command: one that does not decode is neither recorded nor
        carried out; nor is a change past the appliance's budget for them (CHANGES_PER_S over
        all clients: each may restart the filter, whose start takes up to 30 ms of the loop)."""
        c = decode_command(m)
        if isinstance(c, CHANGES) and not self._changes.allow():
            raise ValueError(f"busy: at most {CHANGES_PER_S:g} changes a second, over all "
                             "clients; ask again")
        try:
            if isinstance(c, SetObserver):
                return self._set_observer(c)  # its event when the build is done
            reply = self._carry_out(c)
        except ValueError as e:
            self._command_event(c, e)
            raise
        self._command_event(c, None)
        return reply

    def _command_event(self, c: Command, error: Exception | None) -> None:
        self.event({"event": "command", **encode_command(c), "ok": error is None,
                    **({"error": str(error)} if error is not None else {})})

    def _set_observer(self, c: SetObserver) -> Future:
        """The new observer built on the builder thread, then handed to the loop; one at a
        time (another asked for meanwhile is refused)."""
        with self._building_lock:
            if self._building is not None and not self._building.done():
                raise ValueError("an observer is being built; ask again when it is done")
            fut: Future = Future()
            self._building = fut

        def build() -> None:
            fut.set_running_or_notify_cancel()
            try:
                fut.set_result(self._build_and_use(c))
            except Exception as e:  # noqa: BLE001 (the client gets it in its reply)
                fut.set_exception(e)

        # a daemon: a build still compiling when the service stops must not hold it up
        threading.Thread(target=build, name="observer-builder", daemon=True).start()
        return fut

    def _build_and_use(self, c: SetObserver) -> dict:
        try:
            obs = self.build_observer(c.observer, c.particles, c.seed, c.backend)
        except BoomstateError as e:  # a bad particle count, seed or backend
            err = ValueError(str(e))
            self._command_event(c, err)
            raise err from None
        desc = obs.describe()
        self.loop.command(UseObserver(obs, desc))
        self._command_event(c, None)
        return desc

    def _carry_out(self, c: Command) -> dict:
        match c:
            case SetSensors(sensors=text):
                try:
                    mask = parse_sensor_set(text)
                except BoomstateError as e:  # an unknown channel
                    raise ValueError(str(e)) from None
                self.loop.command(UseSensors(mask))
                return {"sensors": format_sensor_set(mask)}
            case Reset():
                self.loop.command(RestartFilter())
                return {}
            case Record(action=action):
                if self.recorder is None:
                    raise ValueError("recording is not configured: start with --record DIR")
                self.recorder.command(action)
                return {"action": action}
            case ReplayControl(action=action, value=value):
                return self.source.control(action, value)
            case Status():
                return {"counters": self.counters(), "loop": dict(self.loop.stats)}
        raise ValueError(f"unknown command {c.cmd!r}")


def _float(v) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


def _by_name(names: tuple[str, ...], a) -> dict[str, float | None]:
    return {n: _float(v) for n, v in zip(names, a, strict=True)}

