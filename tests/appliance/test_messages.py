"""The control protocol's typed messages: one encode and one decode each, and bad fields refused
with a message that names them (before anything reaches the running appliance)."""

import dataclasses
import math

import msgpack
import pytest

from appliance.core.messages import (
    COMMANDS,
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
from tests.tui.screen_data import SNAPSHOT, WIRE


def test_a_snapshot_survives_the_wire():
    wire = SNAPSHOT.to_wire()
    assert wire["type"] == "snapshot" and "replay" not in wire
    back = Snapshot.from_wire(msgpack.unpackb(msgpack.packb(wire)))
    assert back == SNAPSHOT
    replaying = dataclasses.replace(SNAPSHOT, replay={"paused": True, "speed": 2.0})
    assert Snapshot.from_wire(replaying.to_wire()).replay == {"paused": True, "speed": 2.0}


def test_a_snapshot_missing_a_field_is_refused_by_name_and_extra_keys_are_ignored():
    short = {k: v for k, v in WIRE.items() if k not in ("sigma", "health")}
    with pytest.raises(ValueError, match="lacks sigma, health"):
        Snapshot.from_wire(short)
    assert Snapshot.from_wire({**WIRE, "from_a_newer_appliance": 1}) == SNAPSHOT


@pytest.mark.parametrize("command", [
    SetSensors("gyro1,s2"), SetObserver("pf", particles=256, seed=9, backend="cpu"),
    SetObserver("ukf"), Reset(), Record("rotate"), ReplayControl("seek_by", -5.0),
    ReplayControl("pause"), Status()])
def test_every_command_decodes_to_what_was_encoded(command):
    wire = msgpack.unpackb(msgpack.packb({**encode_command(command), "id": 7}))
    assert decode_command(wire) == command
    assert COMMANDS[wire["cmd"]] is type(command)


def test_the_ui_list_form_of_a_sensor_set_is_read_as_the_string_form():
    assert decode_command({"cmd": "set_sensors", "sensors": ["s1", "gyro1"]}) == \
        SetSensors("s1,gyro1")


@pytest.mark.parametrize("message, error", [
    ({"cmd": "frobnicate"}, "unknown command 'frobnicate'"),
    ({"cmd": b"status"}, "unknown command"),
    ({}, "unknown command None"),
    ({"cmd": "set_sensors", "sensors": 3}, "sensors must be"),
    ({"cmd": "set_sensors", "sensors": [b"s1"]}, "sensors must be"),
    ({"cmd": "set_observer", "observer": "kalman"}, "observer must be one of ukf, pf"),
    ({"cmd": "set_observer", "observer": "pf", "particles": math.inf}, "particles must be a "
                                                                         "whole number"),
    ({"cmd": "set_observer", "observer": "pf", "particles": 1.5}, "particles must be a whole"),
    ({"cmd": "set_observer", "observer": "pf", "particles": True}, "particles must be a whole"),
    ({"cmd": "set_observer", "observer": "pf", "particles": b"\x00"}, "particles must be"),
    ({"cmd": "set_observer", "observer": "pf", "particles": 1 << 40}, r"particles must be in"),
    ({"cmd": "set_observer", "observer": "pf", "particles": 8}, r"particles must be in \[16, "),
    ({"cmd": "status", "x": b"\x00" * 10}, r"status: unknown key 'x' \(known: cmd, id\)"),
    ({"cmd": "reset", "event": "reset"}, r"reset: unknown key 'event'"),
    ({"cmd": "set_sensors", "sensors": "s1", "recv_ns": 5}, r"unknown key 'recv_ns' \(known: "
                                                             r"cmd, id, sensors\)"),
    ({"cmd": "set_sensors", "sensors": "s1", 7: 1}, r"unknown key 7 "),
    ({"cmd": "set_observer", "observer": "pf", "seed": -1}, r"seed must be in \[0, "),
    ({"cmd": "set_observer", "observer": "pf", "backend": 1}, "backend must be a string"),
    ({"cmd": "record", "action": "pause"}, "action must be one of start, stop, rotate"),
    ({"cmd": "record"}, "action must be a string"),
    ({"cmd": "replay", "action": "seek", "value": math.nan}, "value must be a finite number"),
    ({"cmd": "replay", "action": "seek", "value": "5"}, "value must be a finite number"),
])
def test_a_bad_command_is_refused_naming_its_field(message, error):
    with pytest.raises(ValueError, match=error):
        decode_command(message)


def test_a_whole_float_is_a_whole_number():
    c = decode_command({"cmd": "set_observer", "observer": "pf", "particles": 512.0})
    assert c.particles == 512 and isinstance(c.particles, int)


def test_particles_are_capped_by_the_cores_there_are(monkeypatch):
    """set_observer takes at most LIVE_PARTICLES_PER_CORE a core: a count that cannot keep
    1 kHz, or cannot be allocated, is refused before any observer is built."""
    from appliance.core import messages

    monkeypatch.setattr(messages.os, "cpu_count", lambda: 4)
    cap = 4 * messages.LIVE_PARTICLES_PER_CORE
    assert messages.live_particle_cap() == cap
    ok = decode_command({"cmd": "set_observer", "observer": "pf", "particles": cap, "id": 3})
    assert ok.particles == cap
    with pytest.raises(ValueError, match=rf"particles must be in \[16, {cap + 1}\)"):
        decode_command({"cmd": "set_observer", "observer": "pf", "particles": cap + 1})
