"""`boomstate replay`: a recording fed through the live appliance's own code path again.

The recorded raw datagrams (or CAN frames) go, with their receive times and in their order,
through the same decoder, ring buffer and estimation loop as live, at the recorded pace
(scaled) or as fast as possible. With no observer or sensor options the recorded
configuration applies, and every recorded command (sensor set, observer switch, reset) at the
step it took effect: the loop's order of steps depends on the arrivals alone, so the replay
steps exactly as the live run did and its estimates are the recorded ones, bit for bit (the
float32 columns and each block's CRC of the full float64 state and covariance). Where they
differ, the first difference is reported. A simulated recording (``/sensors``) is encoded into
datagrams first and replayed the same way.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from appliance.config import Config, config_from_metadata, load_config
from appliance.core.channels import format_sensor_set, parse_sensor_set
from appliance.core.errors import ConfigError, RecordingError
from appliance.core.ring import SampleRing
from appliance.live.loop import EstimationLoop, LoopSettings
from appliance.live.loop_commands import (
    LoopCommand,
    RestartFilter,
    UseObserver,
    UseSensors,
)
from appliance.recording.files import open_recording
from appliance.recording.files import warm_up as warm_up_files
from appliance.recording.mcap_read import LiveRecording
from appliance.replay.player import sleep_until
from appliance.replay.report import compare
from drivers.base import new_counters
from drivers.canbus.layout import load_layout
from drivers.canbus.source import CycleAssembler
from drivers.replay import SampleFeeder
from drivers.udp.source import UdpDecoder
from observers.factory import make_observer, warm_up
from observers.model.params import CraneParams, load_params, params_from_metadata

#: frames delivered between two polls of a replay as fast as possible
MAX_CHUNK = 512


@dataclass(frozen=True)
class ReplayOptions:
    speed: float = math.inf        # 1 = recorded pace; inf = as fast as possible
    observer: str | None = None    # None: as recorded (with its switches)
    particles: int | None = None
    seed: int | None = None
    backend: str | None = None     # the particle filter's; None: the configured one
    sensors: str | None = None     # None: as recorded (with its toggles)
    t_from: float | None = None    # seconds from the first frame
    t_to: float | None = None
    tuning: str | None = None      # None: as recorded; else this observers.toml
    params: str | None = None      # None: the crane as recorded; else this parameter file

    @property
    def as_recorded(self) -> bool:
        return self.observer is None and self.sensors is None and self.t_from is None \
            and self.t_to is None


def recorded_config(rec: LiveRecording, origin: str) -> Config:
    """The configuration the recorded appliance ran with, less where it wrote to (control
    socket, recording, outputs): those are the replay's own."""
    meta = rec.metadata.get("config")
    if not meta:
        return load_config()
    try:
        return config_from_metadata(meta, origin, ("control", "record", "output"))
    except ConfigError as e:
        raise RecordingError(str(e)) from None


def recorded_crane(rec: LiveRecording, cfg: Config, opts: ReplayOptions,
                   origin: str) -> CraneParams:
    """The crane the replay's observer knows: the parameter file of --params; else the one the
    recorded observer ran with (its ``observer_crane`` metadata: to the bit, even where the
    file has been tared again since or is not on this machine); else, for a recording from
    before that record, the file its configuration names."""
    if opts.params is not None:
        return load_params(opts.params)
    meta = rec.metadata.get("observer_crane")
    if meta:
        try:
            return params_from_metadata(meta, origin)
        except ConfigError as e:
            raise RecordingError(str(e)) from None
    return load_params(cfg.observer.params or None)


def recorded_frames(rec: LiveRecording, opts: ReplayOptions):
    """(kind, [(recv_ns, payload...)]) within the time window: the raw datagrams or CAN frames
    where the recording has them, else its samples (kind "samples": (recv_ns, t_ns, seq,
    values))."""
    if rec.raw_udp:
        kind, frames = "udp", rec.raw_udp
    elif rec.raw_can:
        kind, frames = "can", rec.raw_can
    elif rec.samples and len(rec.samples.get("t_ns", ())):
        s = rec.samples
        kind, frames = "samples", list(zip(s["recv_ns"].tolist(), s["t_ns"].tolist(),
                                           s["seq"].tolist(), s["values"], strict=True))
    else:
        raise RecordingError("the recording holds no raw frames or samples to replay")
    t0 = frames[0][0]
    lo = t0 + int((opts.t_from or 0) * 1e9)
    hi = t0 + int(opts.t_to * 1e9) if opts.t_to is not None else 2**63
    return kind, [f for f in frames if lo <= f[0] <= hi]


def _schedule(rec: LiveRecording, opts: ReplayOptions, build
              ) -> list[tuple[int, LoopCommand]]:
    """The recorded sensor, observer and reset changes as loop commands at their steps (those
    the options do not override)."""
    out: list[tuple[int, LoopCommand]] = []
    for e in rec.events:
        kind = e.get("event")
        if "step" not in e:
            continue
        if kind == "sensors" and opts.sensors is None:
            out.append((e["step"], UseSensors(np.array(e["mask"], dtype=np.bool_))))
        elif kind == "observer" and opts.observer is None:
            obs = build(e["observer"], e.get("particles"), e.get("seed"), e.get("backend"))
            out.append((e["step"], UseObserver(obs, {k: v for k, v in e.items()
                                                     if k not in ("event", "seq", "step",
                                                                  "recv_ns")})))
        elif kind == "reset":
            out.append((e["step"], RestartFilter()))
    return sorted(out, key=lambda x: x[0])


def replay(path: str | Path, opts: ReplayOptions = ReplayOptions(),
           progress: Callable[[int, int], None] | None = None) -> dict:
    """Replay ``path``; returns a report with timing, counts and, for a replay as recorded,
    whether (and where first) the estimates differ. progress(frames fed, frames) as it goes."""
    path = Path(path)
    t_start = time.perf_counter()
    warm_up_files()  # kernel start-up (as for estimate): not in the read or replay times
    t_read = time.perf_counter()
    rec = open_recording(path).as_received()
    cfg = recorded_config(rec, str(path))
    kind, frames = recorded_frames(rec, opts)
    read_s = time.perf_counter() - t_read

    crane = recorded_crane(rec, cfg, opts, str(path))

    def build(kind_, particles=None, seed=None, backend=None):
        pf = kind_ == "pf"
        return make_observer(kind_, None, opts.tuning or cfg.observer.tuning or None,
                             particles if pf else None,
                             seed if pf else None, backend if pf else None, params=crane)

    if opts.observer is None:
        obs = build(cfg.observer.kind, cfg.observer.particles, cfg.observer.seed,
                    cfg.observer.backend)
    else:
        obs = build(opts.observer, opts.particles, opts.seed, opts.backend)
    sensors = cfg.observer.sensors if opts.sensors is None else opts.sensors
    t_warm = time.perf_counter()
    warm_up(obs)
    startup_s = (time.perf_counter() - t_warm) + (t_read - t_start)
    ring = SampleRing(max(cfg.input.ring, 16))
    blocks: list[dict] = []
    events: list[dict] = []

    def sink(k, payload):
        if k == "estimates":
            blocks.append(payload)
        elif k == "event":
            events.append(payload)

    settings = LoopSettings.from_config(cfg)
    dec, counters = decoder(kind, cfg, ring)
    loop = EstimationLoop(ring, counters, obs, parse_sensor_set(sensors), settings, sink=sink)
    loop.schedule = _schedule(rec, opts, build)
    t_calc = time.perf_counter()
    late_ns = _feed(kind, frames, opts.speed, loop, dec, progress)
    loop.finish()
    loop.flush()
    calc_s = time.perf_counter() - t_calc
    loop.close()
    span_s = (frames[-1][0] - frames[0][0]) / 1e9 if len(frames) > 1 else 0.0
    report = {"recording": str(path), "frames": len(frames), "source": kind,
              "steps": loop.stats["processed"], "read_s": read_s, "calc_s": calc_s,
              "startup_s": startup_s,
              "recorded_span_s": span_s,
              "realtime_factor": span_s / calc_s if calc_s > 0 else math.inf,
              "observer": loop.observer.name,
              "observer_settings": loop.observer.describe(),
              "sensors": format_sensor_set(loop.mask), "counters": counters,
              "pace_error_mean_us": late_ns / 1e3, "truncated": rec.truncated,
              "estimates": _concat(blocks)}
    if opts.as_recorded and rec.estimates.get("seq") is not None and len(rec.estimates["seq"]):
        report["compare"] = compare(rec, blocks, partial=rec.truncated)
    return report


def _feed(kind: str, frames: list, speed: float, loop: EstimationLoop, src,
          progress: Callable[[int, int], None] | None = None) -> float:
    """Every frame through the source and the loop; returns the mean lateness of a paced
    replay against the recorded receive times (ns; 0 for max speed). As fast as possible the
    loop is polled after a chunk of frames, or when the ring is half full (a datagram may
    carry a batch), which steps exactly as a poll after each: its order of steps follows
    from the arrivals alone."""
    paced = math.isfinite(speed)
    ring = loop.ring
    wall0 = time.monotonic_ns()
    rec0 = frames[0][0] if frames else 0
    late = 0
    for n, f in enumerate(frames, start=1):
        recv = f[0]
        if paced:
            due = wall0 + int((recv - rec0) / speed)
            sleep_until(due)
            late += time.monotonic_ns() - due
        deliver(kind, src, recv, f)
        if paced or n % MAX_CHUNK == 0 or 2 * len(ring) >= ring.capacity or n == len(frames):
            loop.poll(now_ns=recv)
            if progress is not None and (n % MAX_CHUNK == 0 or n == len(frames)):
                progress(n, len(frames))
    if kind == "can":
        src.close()
        loop.poll(now_ns=frames[-1][0] if frames else 0)
    return late / len(frames) if paced and frames else 0.0


def decoder(kind: str, cfg: Config, ring: SampleRing):
    """(the live source's decoder for ``kind``, its counters), built from the configuration."""
    if kind == "udp":
        # recorded datagrams were verified when they came: their tags are cut off unread
        dec = UdpDecoder(ring, list(cfg.input.udp_allow) or None,
                         tagged=bool(cfg.input.udp_key))
        return dec, dec.counters
    if kind == "samples":
        feeder = SampleFeeder(ring)
        return feeder, feeder.counters
    counters = new_counters()
    return CycleAssembler(load_layout(cfg.input.dbc or None), ring, counters,
                          int(1e9 / cfg.input.rate_hz),
                          int(cfg.input.can_cycle_timeout_ms * 1e6)), counters


def deliver(kind: str, dec, recv_ns: int, f: tuple) -> None:
    """One recorded frame into its decoder, as the live source hands it over."""
    if kind == "udp":
        dec.handle(recv_ns, f[1], f[2])
        return
    if kind == "samples":
        dec.handle(recv_ns, f[1], f[2], f[3])
        return
    if dec.have and recv_ns - dec.recv_ns > 2 * dec.timeout_ns:
        dec.idle(recv_ns)  # the source's receive timeout would have closed it
    dec.frame(recv_ns, f[1], f[2], f[3] or None)  # unwrapped by arrival, as live


def _concat(blocks: list[dict]) -> dict[str, np.ndarray]:
    if not blocks:
        return {}
    return {k: np.concatenate([b[k] for b in blocks]) for k in blocks[0]}
