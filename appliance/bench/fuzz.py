"""Random control frames for fuzzing the control socket: any msgpack types, bytes, ext, deep
nesting, huge and non-finite numbers, unknown and known commands with wrong fields. Shared by
the control-fuzz test and ``boomstate bench --soak``."""

from __future__ import annotations

import math
import random

import msgpack

from appliance.core.framing import HEADER, ControlClient
from appliance.core.messages import COMMANDS

KEYS = ("cmd", "id", "sensors", "observer", "particles", "seed", "backend", "action", "value",
        "rate_hz", "x", "event", "recv_ns", "")


def scalar(r: random.Random):
    return r.choice([
        None, True, False, 0, -1, 2**63 - 1, -(2**63), 2**64 - 1, r.randint(-10**6, 10**6),
        math.inf, -math.inf, math.nan, 1e308, -0.0, r.random(), "", "pf", "ukf", "all",
        "s1,s2", "none", "start", "rotate", "seek_by", "x" * r.randint(0, 300),
        bytes(r.randrange(256) for _ in range(r.randint(0, 40))),
        msgpack.ExtType(r.randint(0, 127), b"\x01\x02"), "ünïcødé"])


def value(r: random.Random, depth: int = 0):
    roll = r.random()
    if depth > 12 or roll < 0.6:
        return scalar(r)
    if roll < 0.8:
        return [value(r, depth + 1) for _ in range(r.randint(0, 4))]
    return {scalar(r) if r.random() < 0.2 else r.choice(KEYS): value(r, depth + 1)
            for _ in range(r.randint(0, 4))}


def frame(r: random.Random):
    """A command map with a known or unknown cmd and random fields, or any value at all. A
    valid "record stop" becomes "rotate": a stop is obeyed, not a fault, and a fuzz run
    counts the samples recorded."""
    if r.random() < 0.15:
        return value(r)
    m = {"cmd": r.choice([*COMMANDS, "snapshot", "subscribe", "nope", 7, None, b"status"])}
    for _ in range(r.randint(0, 3)):
        m[r.choice(KEYS[1:])] = value(r)
    if m["cmd"] == "record" and m.get("action") == "stop":
        m["action"] = "rotate"
    return m


def deep(n: int) -> bytes:
    """A frame of a map nesting n arrays deep (written by hand: msgpack's own packer stops
    at 512 levels, a hostile client's need not)."""
    body = b"\x81\xa3cmd" + b"\x91" * n + b"\x00"
    return HEADER.pack(len(body)) + body


def fuzz_one(clients: list[ControlClient], k: int, r: random.Random, n: int, path: str,
             read_replies: bool = False) -> bool:
    """Frame number n to clients[k]: a random one, or every 97th a map nesting 5,000 (odd
    n) or 64 levels deep. A connection the appliance ended (a frame that is not a map, a
    client that never reads) is opened again in its place; returns whether it was.
    read_replies: the replies waiting are read and thrown away (a fuzzer that never reads
    is a fault of its own, which the appliance ends)."""
    c = clients[k]
    try:
        if n % 97:
            c.send(frame(r))
        else:
            c.sock.sendall(deep(5000 if n % 2 else 64))
        if read_replies:
            c.sock.setblocking(False)
            try:
                while c.sock.recv(65536):
                    pass
            except BlockingIOError:
                pass
            finally:
                c.sock.setblocking(True)
        return False
    except OSError:
        c.close()
        clients[k] = ControlClient(path)
        return True
