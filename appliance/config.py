"""The appliance's configuration: defaults < TOML file < command-line flags, one frozen tree.

Every option is a (section, key) in OPTIONS with its type, default, check and help; the TOML
file uses the same sections and keys, and every option has the flag ``--SECTION-KEY`` (with
``_`` as ``-``). An unknown section or key, a wrong type or a value out of range is a
ConfigError that names the file, the key and the reason.
"""

from __future__ import annotations

import json
import math
import os
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from types import MappingProxyType

from appliance.core.channels import MEASUREMENT_CHANNELS
from appliance.core.errors import ConfigError
from drivers.udp.allow import parse_networks


def default_socket() -> str:
    run = os.environ.get("XDG_RUNTIME_DIR")
    return str(Path(run) / "boomstate.sock") if run else f"/tmp/boomstate-{os.getuid()}.sock"


def _address(v: str) -> str | None:
    if v == "":
        return None
    host, sep, port = v.rpartition(":")
    if not sep or not port.isdigit() or not 0 <= int(port) <= 65535:
        return "must be HOST:PORT (PORT in 0..65535)"
    return None


def _can(v: str) -> str | None:
    if v == "":
        return None
    iface, sep, chan = v.partition(":")
    if not sep or not iface or not chan:
        return "must be INTERFACE:CHANNEL, e.g. socketcan:can0, virtual:crane, slcan:/dev/ttyACM0"
    return None


def _sensors(v: str) -> str | None:
    if v in ("all", "none", ""):
        return None
    bad = [s for s in v.split(",") if s.strip() not in MEASUREMENT_CHANNELS]
    return (f"unknown sensor {bad[0]!r}: choose from {', '.join(MEASUREMENT_CHANNELS)}, all, "
            "none") if bad else None


def _range(lo: float, hi: float):
    def check(v):
        ok = math.isfinite(v) and lo <= v <= hi
        return None if ok else f"must be in [{lo:g}, {hi:g}]"
    return check


def _choice(*names: str):
    return lambda v: None if v in names else f"must be one of {', '.join(names)}"


def _any(v) -> None:
    return None


def _networks(v: list) -> str | None:
    try:
        parse_networks(v)
    except ValueError as e:
        return str(e)
    return None


#: (section, key, type, default, check, help)
OPTIONS = (
    ("input", "udp", str, "127.0.0.1:9870", _address,
     "UDP HOST:PORT to receive sensor datagrams on ('' : off)"),
    ("input", "udp_allow", list, [], _networks,
     "sender addresses and networks accepted, e.g. [\"10.0.0.7\", \"10.0.1.0/24\"] ([]: any)"),
    ("input", "udp_key", str, "", _any,
     "a key file: datagrams must carry its HMAC-SHA256 tag (drivers/udp/auth.py; '': off)"),
    ("input", "can", str, "", _can, "CAN INTERFACE:CHANNEL ('': off), e.g. socketcan:can0"),
    ("input", "can_bitrate", int, 1_000_000, _range(10_000, 1_000_000), "CAN bit rate (bit/s)"),
    ("input", "can_cycle_timeout_ms", float, 2.0, _range(0.1, 10_000),
     "a CAN cycle still missing frames is sent on after this silence (ms)"),
    ("input", "dbc", str, "", _any,
     "CAN frame layout (default: the shipped drivers/canbus/crane.dbc)"),
    ("input", "rate_hz", float, 1000.0, _range(1, 100_000), "the sensors' nominal rate (Hz)"),
    ("input", "ring", int, 8192, _range(16, 1 << 24), "ring buffer capacity (samples)"),
    ("observer", "kind", str, "ukf", _choice("ukf", "pf"), "ukf or pf"),
    ("observer", "particles", int, 1024, _range(16, 10_000_000), "particle count (pf)"),
    ("observer", "seed", int, 0, _range(0, 2**63 - 1), "random seed (pf)"),
    ("observer", "backend", str, "auto", _choice("auto", "cpu", "serial", "parallel", "cuda"),
     "particle filter backend"),
    ("observer", "sensors", str, "all", _sensors, "measured channels: all, none or s1,gyro1,.."),
    ("observer", "params", str, "", _any, "crane parameter file (default: shipped)"),
    ("observer", "tuning", str, "", _any, "observer tuning file (default: shipped)"),
    ("loop", "reorder_ms", float, 0.0, _range(0, 100), "wait for a missing sample (ms)"),
    ("loop", "sensor_timeout_ms", float, 100.0, _range(1, 60_000),
     "a channel silent for longer is stale (ms)"),
    ("loop", "max_gap_s", float, 1.0, _range(0.001, 3600), "a longer silence restarts the filter"),
    ("watchdog", "require_input_s", float, 30.0, _range(0, 86_400),
     "no systemd watchdog ping after this long without a sample (0: input not required)"),
    ("watchdog", "max_backlog_ms", float, 200.0, _range(1, 60_000),
     "no systemd watchdog ping while more than this much input waits"),
    ("output", "udp", str, "", _address, "send estimates to HOST:PORT ('': off)"),
    ("output", "rate_hz", float, 40.0, _range(0.1, 1000), "estimate output rate (Hz)"),
    ("output", "foxglove", str, "", _address,
     "serve the live channels to Foxglove (WebSocket) on HOST:PORT, e.g. 127.0.0.1:8765 "
     "('': off)"),
    ("output", "foxglove_rate_hz", float, 100.0, _range(0, 10_000),
     "the live view's samples and estimates at most this often (Hz; 0: every one; the "
     "recording keeps every one)"),
    ("control", "socket", str, "", _any, "control socket path (default: per user runtime dir)"),
    ("control", "max_snapshot_hz", float, 40.0, _range(0.1, 40), "snapshot rate limit (Hz)"),
    ("record", "dir", str, "", _any, "record into this folder ('': no recording)"),
    ("record", "enabled", bool, True, _any, "start recording at start-up (when dir is set)"),
    ("record", "rotate_minutes", float, 10.0, _range(0.05, 1440), "start a new file after"),
    ("record", "rotate_mb", float, 256.0, _range(1, 1e6), "start a new file past this size"),
    ("record", "flush_s", float, 1.0, _range(0.05, 10),
     "close a chunk this often (s): what a crash can lose"),
    ("record", "fsync", bool, True, _any, "fsync after every chunk"),
)
SECTIONS = tuple(dict.fromkeys(o[0] for o in OPTIONS))
_BY_KEY = {(o[0], o[1]): o for o in OPTIONS}


@dataclass(frozen=True)
class InputConfig:
    udp: str
    udp_allow: tuple[str, ...]
    udp_key: str
    can: str
    can_bitrate: int
    can_cycle_timeout_ms: float
    dbc: str
    rate_hz: float
    ring: int


@dataclass(frozen=True)
class ObserverConfig:
    kind: str
    particles: int
    seed: int
    backend: str
    sensors: str
    params: str
    tuning: str


@dataclass(frozen=True)
class LoopConfig:
    reorder_ms: float
    sensor_timeout_ms: float
    max_gap_s: float


@dataclass(frozen=True)
class WatchdogConfig:
    require_input_s: float
    max_backlog_ms: float


@dataclass(frozen=True)
class OutputConfig:
    udp: str
    rate_hz: float
    foxglove: str
    foxglove_rate_hz: float


@dataclass(frozen=True)
class ControlConfig:
    socket: str
    max_snapshot_hz: float


@dataclass(frozen=True)
class RecordConfig:
    dir: str
    enabled: bool
    rotate_minutes: float
    rotate_mb: float
    flush_s: float
    fsync: bool


#: the typed section of each [section] of OPTIONS (a test checks they hold the same keys)
SECTION_TYPES = {"input": InputConfig, "observer": ObserverConfig, "loop": LoopConfig,
                 "watchdog": WatchdogConfig, "output": OutputConfig, "control": ControlConfig,
                 "record": RecordConfig}


@dataclass(frozen=True)
class Config:
    """One value per option, by typed section: ``cfg.loop.reorder_ms``. ``values`` holds the
    same values by "section.key" (for recording metadata and flags)."""

    values: MappingProxyType
    origin: str = "defaults"
    input: InputConfig = field(init=False)
    observer: ObserverConfig = field(init=False)
    loop: LoopConfig = field(init=False)
    watchdog: WatchdogConfig = field(init=False)
    output: OutputConfig = field(init=False)
    control: ControlConfig = field(init=False)
    record: RecordConfig = field(init=False)

    def __post_init__(self):
        for section, typ in SECTION_TYPES.items():
            object.__setattr__(self, section, typ(**{
                f.name: self.values[f"{section}.{f.name}"] for f in fields(typ)}))

    def as_overrides(self, drop_sections: tuple[str, ...] = ()) -> dict[str, object]:
        """The values as load_config's overrides ("section.key": value, lists as lists), less
        those of ``drop_sections``: this configuration, to build on."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in self.values.items()
                if k.partition(".")[0] not in drop_sections}

    def as_metadata(self) -> dict[str, str]:
        """Every option's value as JSON, by "section.key": a recording's config metadata."""
        return {k: json.dumps(list(v) if isinstance(v, tuple) else v)
                for k, v in self.values.items()}


def config_from_metadata(meta: dict[str, str], origin: str,
                         drop_sections: tuple[str, ...] = ()) -> Config:
    """The configuration a recording's metadata (Config.as_metadata) holds, less the options
    of ``drop_sections``, over the defaults; ConfigError names a value that is not JSON."""
    try:
        values = {k: json.loads(v) for k, v in meta.items()}
    except json.JSONDecodeError as e:
        raise ConfigError(f"{origin}: its config metadata is not JSON: {e}") from None
    return load_config(None, {k: v for k, v in values.items()
                              if k.partition(".")[0] not in drop_sections})


def _coerce(value, typ, where: str):
    if typ is float and type(value) in (int, float):
        return float(value)
    if typ is list:
        if type(value) is list and all(type(x) is str for x in value):
            return tuple(value)
        raise ConfigError(f"{where}: must be a list of strings, got {value!r}")
    if type(value) is not typ:
        raise ConfigError(f"{where}: must be {typ.__name__}, got {type(value).__name__} "
                          f"{value!r}")
    return value


def _set(values: dict, section: str, key: str, value, origin: str) -> None:
    where = f"{origin}: [{section}] {key}"
    if (section, key) not in _BY_KEY:
        known = ", ".join(o[1] for o in OPTIONS if o[0] == section)
        raise ConfigError(f"{where}: unknown key (known in [{section}]: {known})")
    _, _, typ, _, check, _ = _BY_KEY[(section, key)]
    v = _coerce(value, typ, where)
    problem = check(v)
    if problem:
        raise ConfigError(f"{where}: {problem}, got {value!r}")
    values[f"{section}.{key}"] = v


def load_config(path: str | Path | None = None, overrides: dict[str, object] | None = None
                ) -> Config:
    """Defaults, then the TOML file at ``path``, then ``overrides`` {"section.key": value}."""
    values = {f"{s}.{k}": (tuple(d) if isinstance(d, list) else d)
              for s, k, _, d, _, _ in OPTIONS}
    origin = "defaults"
    file_keys: set[str] = set()
    if path is not None:
        origin = str(path)
        try:
            doc = tomllib.loads(Path(path).read_text())
        except OSError as e:
            raise ConfigError(f"{origin}: cannot read: {e.strerror}") from e
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
            raise ConfigError(f"{origin}: not valid TOML: {e}") from e
        for section, table in doc.items():
            if section not in SECTIONS:
                raise ConfigError(f"{origin}: unknown section [{section}] (known: "
                                  f"{', '.join(SECTIONS)})")
            if not isinstance(table, dict):
                raise ConfigError(f"{origin}: '{section}' must be a [section] table")
            for key, value in table.items():
                _set(values, section, key, value, origin)
                file_keys.add(f"{section}.{key}")
    for name, value in (overrides or {}).items():
        section, _, key = name.partition(".")
        _set(values, section, key, value, "command line")
    explicit = {n for n in values if n in (overrides or {})} | file_keys
    if values["input.can"] != "" and "input.udp" not in explicit:
        values["input.udp"] = ""  # a CAN input replaces the default UDP one
    if values["input.udp"] == "" and values["input.can"] == "":
        raise ConfigError(f"{origin}: no input: set [input] udp or can")
    if values["input.udp"] != "" and values["input.can"] != "":
        raise ConfigError(f"{origin}: [input] udp and can are both set: choose one source")
    if values["control.socket"] == "":
        values["control.socket"] = default_socket()
    return Config(MappingProxyType(values), origin)


def flag_name(section: str, key: str) -> str:
    return f"--{section}-{key}".replace("_", "-")


def parse_flag_value(text: str, section: str, key: str):
    """A flag's text as the option's type (lists comma-separated, bools true/false)."""
    typ = _BY_KEY[(section, key)][2]
    where = f"{flag_name(section, key)}"
    try:
        if typ is bool:
            if text.lower() not in ("true", "false", "1", "0", "yes", "no", "on", "off"):
                raise ValueError
            return text.lower() in ("true", "1", "yes", "on")
        if typ is list:
            return [s for s in text.split(",") if s]
        return typ(text)
    except ValueError:
        raise ConfigError(f"{where}: not a valid {typ.__name__}: {text!r}") from None
