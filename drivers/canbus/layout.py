"""The CAN frame layout, compiled from the DBC file (drivers/canbus/crane.dbc) for the hot path.

cantools reads the DBC once; each frame id becomes a list of (channel index, start bit, length,
signed, scale, offset), so decoding a frame is one int.from_bytes and a shift and mask per
signal, the same arithmetic (raw * scale + offset) as cantools' own decoder (a test proves they
agree on random frames). Little-endian (Intel) signals only; the DBC must give every frame a
``counter`` signal (the cycle number modulo 256) and name the other signals after the channels
(appliance.core.channels.CHANNELS).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import cantools

from appliance.core.channels import CHANNELS
from appliance.core.errors import ConfigError

COUNTER = "counter"


@dataclass(frozen=True)
class Signal:
    channel: int  # index into CHANNELS; -1 for the counter
    start: int
    length: int
    signed: bool
    scale: float
    offset: float
    lo: int  # raw range, for encoding
    hi: int


@dataclass(frozen=True)
class FrameLayout:
    frame_id: int
    name: str
    length: int
    signals: tuple[Signal, ...]
    counter: Signal


class CanLayout:
    """Frame id -> FrameLayout, and which channels each cycle should bring."""

    def __init__(self, frames: dict[int, FrameLayout], origin: str):
        self.frames, self.origin = frames, origin
        self.channels = sorted({s.channel for f in frames.values() for s in f.signals})

    def decode(self, frame_id: int, data: bytes):
        """(counter, [(channel, value)]) of a known frame; None for an unknown id; raises
        ValueError for a frame shorter than its layout."""
        f = self.frames.get(frame_id)
        if f is None:
            return None
        if len(data) < f.length:
            raise ValueError(f"frame 0x{frame_id:x} has {len(data)} bytes, the DBC says "
                             f"{f.length}")
        word = int.from_bytes(data[:f.length], "little")
        out = []
        for s in f.signals:
            raw = (word >> s.start) & ((1 << s.length) - 1)
            if s.signed and raw >> (s.length - 1):
                raw -= 1 << s.length
            out.append((s.channel, raw * s.scale + s.offset))
        c = f.counter
        return (word >> c.start) & ((1 << c.length) - 1), out

    def encode(self, frame_id: int, counter: int, values) -> bytes:
        """A frame from channel values (SI; NaN encodes as 0, out of range is clamped)."""
        f = self.frames[frame_id]
        word = (counter & ((1 << f.counter.length) - 1)) << f.counter.start
        for s in f.signals:
            v = values[s.channel]
            raw = 0 if not math.isfinite(v) else round((v - s.offset) / s.scale)
            raw = min(max(raw, s.lo), s.hi)
            word |= (raw & ((1 << s.length) - 1)) << s.start
        return word.to_bytes(f.length, "little")


def load_layout(path: str | Path | None = None) -> CanLayout:
    """Compile a DBC file (the shipped drivers/canbus/crane.dbc when ``path`` is None)."""
    origin = str(path) if path else "drivers/canbus/crane.dbc"
    try:
        if path is None:
            text = resources.files("drivers.canbus").joinpath("crane.dbc").read_text()
            db = cantools.database.load_string(text, database_format="dbc")
        else:
            db = cantools.database.load_file(str(path), database_format="dbc")
    except OSError as e:
        raise ConfigError(f"{origin}: cannot read: {e.strerror}") from e
    except Exception as e:  # cantools raises its own ParseError and others
        raise ConfigError(f"{origin}: not a valid DBC file: {e}") from e
    frames = {}
    for m in db.messages:
        counter, signals = None, []
        for s in m.signals:
            where = f"{origin}: frame {m.name} signal {s.name}"
            if s.byte_order != "little_endian":
                raise ConfigError(f"{where}: only little-endian (Intel) signals are supported")
            lo, hi = (-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1) if s.is_signed \
                else (0, (1 << s.length) - 1)
            if s.name == COUNTER:
                counter = Signal(-1, s.start, s.length, False, 1.0, 0.0, lo, hi)
                continue
            if s.name not in CHANNELS:
                raise ConfigError(f"{where}: not a channel name ({', '.join(CHANNELS)})")
            signals.append(Signal(CHANNELS.index(s.name), s.start, s.length, s.is_signed,
                                  float(s.scale), float(s.offset), lo, hi))
        if counter is None:
            raise ConfigError(f"{origin}: frame {m.name} has no '{COUNTER}' signal")
        frames[m.frame_id] = FrameLayout(m.frame_id, m.name, m.length, tuple(signals), counter)
    if not frames:
        raise ConfigError(f"{origin}: no frames")
    return CanLayout(frames, origin)
