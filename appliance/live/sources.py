"""The live sources, by kind: which one the configuration asks for (config.py allows exactly
one of [input] udp and can), built with the recorder's raw sink where there is one."""

from __future__ import annotations

from collections.abc import Callable

from appliance.config import Config
from appliance.core.ring import SampleRing
from appliance.recording.recorder import Recorder
from drivers.base import Source
from drivers.udp.auth import load_key
from drivers.udp.source import UdpSource, parse_address


def _udp(cfg: Config, ring: SampleRing, recorder: Recorder | None) -> Source:
    host, port = parse_address(cfg.input.udp)
    key = load_key(cfg.input.udp_key) if cfg.input.udp_key else None
    return UdpSource(ring, host, port, list(cfg.input.udp_allow) or None,
                     raw_sink=recorder.raw_udp if recorder else None, key=key)


def _can(cfg: Config, ring: SampleRing, recorder: Recorder | None) -> Source:
    from drivers.canbus.source import CanSource  # python-can loads only for a CAN input

    iface, _, channel = cfg.input.can.partition(":")
    return CanSource(ring, iface, channel, bitrate=cfg.input.can_bitrate,
                     dbc=cfg.input.dbc or None, period_ns=int(1e9 / cfg.input.rate_hz),
                     raw_sink=recorder.raw_can if recorder else None,
                     cycle_timeout_ns=int(cfg.input.can_cycle_timeout_ms * 1e6))


#: each live source by the [input] option that selects it
SOURCE_KINDS: dict[str, Callable[[Config, SampleRing, Recorder | None], Source]] = {
    "udp": _udp, "can": _can}


def make_source(cfg: Config, ring: SampleRing, recorder: Recorder | None) -> Source:
    """The configured source (its [input] option set)."""
    kind = next(k for k in SOURCE_KINDS if getattr(cfg.input, k))
    return SOURCE_KINDS[kind](cfg, ring, recorder)
