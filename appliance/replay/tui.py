"""``boomstate replay --tui``: the appliance on a recording, with the ordinary terminal UI."""

from __future__ import annotations

import math
import tempfile
import threading
from pathlib import Path

from appliance.config import load_config
from appliance.core.ring import SampleRing
from appliance.live.loop_commands import ReplaySeek
from appliance.recording.files import open_recording
from appliance.replay.session import (
    ReplayOptions,
    decoder,
    deliver,
    recorded_config,
    recorded_frames,
)

#: a replay watched by a person starts at the recorded pace
AT_RECORDED_PACE = ReplayOptions(speed=1.0)


def replay_with_tui(path: str | Path, opts: ReplayOptions = AT_RECORDED_PACE) -> int:
    """The appliance on a recording, with the ordinary terminal UI attached (pause, step,
    speed and seek keys added); the recorded configuration, or the options' observer and
    sensors."""
    from appliance.live.runtime import Appliance
    from drivers.replay import ReplaySource
    from tui.app import BoomstateTui

    path = Path(path)
    rec = open_recording(path).as_received()
    cfg = recorded_config(rec, str(path))
    kind, frames = recorded_frames(rec, opts)
    sock = str(Path(tempfile.mkdtemp(prefix="boomstate-replay-")) / "control.sock")
    over = cfg.as_overrides(("control", "record"))
    over["control.socket"] = sock
    if opts.observer is not None:
        over["observer.kind"] = opts.observer
        if opts.particles is not None:
            over["observer.particles"] = opts.particles
        if opts.backend is not None:
            over["observer.backend"] = opts.backend
    if opts.sensors is not None:
        over["observer.sensors"] = opts.sensors
    holder: dict = {}

    def make_source(ring: SampleRing) -> ReplaySource:
        dec, counters = decoder(kind, cfg, ring)
        return ReplaySource(frames, lambda now, f: deliver(kind, dec, now, f), counters,
                            path.name, speed=opts.speed if math.isfinite(opts.speed) else 1.0,
                            on_seek=lambda: holder["app"].loop.command(ReplaySeek()),
                            tracker_owner=dec)

    app = Appliance(load_config(None, over), source_factory=make_source)
    holder["app"] = app
    app.start()
    done = threading.Event()
    housekeeping = threading.Thread(target=app.run, args=(done,), name="housekeeping",
                                    daemon=True)
    housekeeping.start()
    try:
        BoomstateTui(sock).run()
    finally:
        done.set()
        housekeeping.join(timeout=2.0)
        app.stop()
    return 0
