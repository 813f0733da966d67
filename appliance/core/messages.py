"""The control protocol's messages as named types: the ``Snapshot`` the appliance publishes and
the commands its clients send, each with one encode (``to_wire``) and one decode.

On the socket every message is a msgpack map (appliance.core.framing). A snapshot is
``{"type": "snapshot", ...fields}``; a command is ``{"cmd": NAME, "id": ..., ...fields}``.
Decoding checks every field a handler relies on and raises ``ValueError`` naming it, so that
a bad frame from a client is refused with a reply and never reaches the running appliance.
A command with a key it does not know is refused too, naming the key and those it knows: what
the appliance records and carries out is then all that was sent.
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, field, fields
from typing import Any, ClassVar

#: values by name (a state, channel or derived output); None where not finite or not measured
Values = dict[str, float | None]


@dataclass
class Snapshot:
    """What a running appliance is and knows, published on the control socket (10 Hz to the
    terminal UI; once for ``boomstate status``)."""

    wall_ns: int  # the appliance's wall clock when the snapshot was made
    uptime_s: float
    t_ns: int  # sensor time of the latest estimate
    seq: int  # its sample's sequence number
    started: bool  # the filter has been initialised from a first sample
    state: Values  # the estimate, by state name (appliance.core.channels.STATE_NAMES)
    sigma: Values  # its standard deviations
    nis: float | None
    flags: int
    measured: Values  # the latest sample's measurement channels
    measured_state: Values  # the states the position sensors and gyros give on their own
    pressures: Values
    derived: Values  # strokes, stroke rates, forces, tip position of the estimate
    pose: dict[str, list]  # "estimate", "measured": the crane's points (x, y) in m, or None
    sensors: dict[str, bool]  # which channels the filter measures
    stale: list[str]  # channels timed out
    observer: dict[str, Any]  # the observer's describe()
    observer_health: dict[str, Any]  # the observer's counters()
    source: str
    rates: dict[str, float]
    timing: dict[str, Any]
    counters: dict[str, int]  # the source's
    loop: dict[str, int]  # the loop's
    backlog: int
    ring_pushed: int
    ring_overflows: int
    recording: dict[str, Any]
    health: dict[str, Any]
    replay: dict[str, Any] | None = None  # the player's place, on a replay
    #: the augmented unknowns the observer estimates (payload_kg, force_1, ...): [value, sigma]
    unknowns: dict[str, list] = field(default_factory=dict)
    mismatch: bool = False  # the consistency monitor says the model no longer explains the data
    #: per channel (CHANNELS): the samples that carried its value since the start
    seen: dict[str, int] = field(default_factory=dict)

    def to_wire(self) -> dict:
        """The map sent on the socket: the fields as they are (a snapshot is built afresh for
        each publication and never changed; asdict's deep copy was two thirds of its cost,
        paid on the control thread while the estimator waits for the interpreter)."""
        out = {"type": "snapshot", **{f.name: getattr(self, f.name) for f in fields(self)}}
        if self.replay is None:
            del out["replay"]
        return out

    @classmethod
    def from_wire(cls, m: dict) -> Snapshot:
        """A snapshot map from the socket; ValueError names a missing field."""
        optional = ("replay", "unknowns", "mismatch", "seen")
        missing = [f.name for f in fields(cls) if f.name not in m and f.name not in optional]
        if missing:
            raise ValueError(f"a snapshot lacks {', '.join(missing)}")
        return cls(**{f.name: m[f.name] for f in fields(cls) if f.name in m})


# ---- commands ----------------------------------------------------------------------------


def _text(m: dict, key: str, choices: tuple[str, ...] | None = None) -> str:
    v = m.get(key)
    if not isinstance(v, str):
        raise ValueError(f"{key} must be a string" + (f": {', '.join(choices)}" if choices
                                                      else ""))
    if choices is not None and v not in choices:
        raise ValueError(f"{key} must be one of {', '.join(choices)}, got {v!r}")
    return v


def _whole(m: dict, key: str, lo: int, hi: int) -> int | None:
    """An optional whole number in [lo, hi): an int, or a float with an integral value."""
    v = m.get(key)
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ValueError(f"{key} must be a whole number")
    if isinstance(v, float):
        if not (math.isfinite(v) and v.is_integer()):
            raise ValueError(f"{key} must be a whole number, got {v!r}")
        v = int(v)
    if not lo <= v < hi:
        raise ValueError(f"{key} must be in [{lo}, {hi}), got {v}")
    return v


@dataclass(frozen=True)
class SetSensors:
    """Measure these channels (comma-separated names, 'all' or 'none')."""

    cmd: ClassVar[str] = "set_sensors"
    sensors: str

    @classmethod
    def decode(cls, m: dict) -> SetSensors:
        s = m.get("sensors")
        if isinstance(s, list) and all(isinstance(c, str) for c in s):
            return cls(",".join(s))
        if isinstance(s, str):
            return cls(s)
        raise ValueError("sensors must be a list of channel names or a string")


@dataclass(frozen=True)
class SetObserver:
    """Switch the running filter: 'ukf', or 'pf' with its particles, seed and backend."""

    cmd: ClassVar[str] = "set_observer"
    observer: str
    particles: int | None = None
    seed: int | None = None
    backend: str | None = None

    @classmethod
    def decode(cls, m: dict) -> SetObserver:
        backend = m.get("backend")
        if backend is not None and not isinstance(backend, str):
            raise ValueError("backend must be a string")
        return cls(_text(m, "observer", ("ukf", "pf")),
                   _whole(m, "particles", 16, live_particle_cap() + 1),
                   _whole(m, "seed", 0, 1 << 64), backend)


#: particles a running appliance may be switched to, per core: what one core steps at 1 kHz
#: with a margin (0.2 to 0.4 us a particle-step); more would fall behind the sensors, and a
#: count up to 2^31 would ask for hundreds of GB
LIVE_PARTICLES_PER_CORE = 2048


def live_particle_cap() -> int:
    """The most particles set_observer accepts on this machine."""
    return LIVE_PARTICLES_PER_CORE * (os.cpu_count() or 1)


@dataclass(frozen=True)
class Reset:
    """Restart the filter from the next sample."""

    cmd: ClassVar[str] = "reset"

    @classmethod
    def decode(cls, m: dict) -> Reset:
        return cls()


@dataclass(frozen=True)
class Record:
    """Start, stop or rotate the recording."""

    cmd: ClassVar[str] = "record"
    action: str

    @classmethod
    def decode(cls, m: dict) -> Record:
        return cls(_text(m, "action", ("start", "stop", "rotate")))


@dataclass(frozen=True)
class ReplayControl:
    """Control a replay: pause, resume, step, speed VALUE, seek VALUE (see the player)."""

    cmd: ClassVar[str] = "replay"
    action: str
    value: float | None = None

    @classmethod
    def decode(cls, m: dict) -> ReplayControl:
        v = m.get("value")
        if v is not None and (isinstance(v, bool) or not isinstance(v, int | float)
                              or not math.isfinite(v)):
            raise ValueError("value must be a finite number")
        return cls(_text(m, "action"), None if v is None else float(v))


@dataclass(frozen=True)
class Status:
    """The source's and the loop's counters."""

    cmd: ClassVar[str] = "status"

    @classmethod
    def decode(cls, m: dict) -> Status:
        return cls()


Command = SetSensors | SetObserver | Reset | Record | ReplayControl | Status
#: the commands the appliance carries out, by wire name (the control server itself answers
#: subscribe, unsubscribe and snapshot)
COMMANDS: dict[str, type] = {c.cmd: c for c in (SetSensors, SetObserver, Reset, Record,
                                                 ReplayControl, Status)}


#: the keys every command may carry besides its fields (the client's reply id)
COMMON_KEYS = ("cmd", "id")


def decode_command(m: dict) -> Command:
    """A command map from the socket; ValueError for an unknown command, an unknown key or a
    bad field."""
    kind = COMMANDS.get(m.get("cmd")) if isinstance(m.get("cmd"), str) else None
    if kind is None:
        raise ValueError(f"unknown command {repr(m.get('cmd'))[:40]}")
    known = COMMON_KEYS + tuple(f.name for f in fields(kind))
    extra = [k for k in m if k not in known]
    if extra:
        raise ValueError(f"{kind.cmd}: unknown key {repr(extra[0])[:40]} (known: "
                         f"{', '.join(known)})")
    return kind.decode(m)


def encode_command(c: Command) -> dict:
    """The map a client sends for ``c`` (fields left at None are left out)."""
    return {"cmd": c.cmd, **{k: v for k, v in asdict(c).items() if v is not None}}
