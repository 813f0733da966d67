"""The control server's limits, on a server of its own (no appliance behind it): no client,
and no number of clients, can take the socket from the others."""

import logging
import os
import socket
import time

import pytest

from appliance.core.framing import ControlClient
from appliance.live import control
from appliance.live.control import MAX_CLIENTS, ControlServer


@pytest.fixture
def server(tmp_path):
    calls = []

    def command(m):
        calls.append(m["cmd"])
        return {"done": len(calls)}

    srv = ControlServer(tmp_path / "c.sock", snapshot=lambda: None, command=command)
    srv.start()
    yield srv
    srv.close()


def test_one_client_too_many_is_told_so_and_the_others_are_still_served(server):
    clients = [ControlClient(server.path) for _ in range(MAX_CLIENTS)]
    try:
        assert all(c.request("status")["ok"] for c in clients[:3])
        extra = ControlClient(server.path)
        msg = extra.receive()
        assert msg == {"type": "error", "error": f"too many clients (at most {MAX_CLIENTS})"}
        with pytest.raises(ConnectionError):
            extra.receive()
        extra.close()
        assert clients[-1].request("status")["ok"] and server.refused["clients"] == 1
        clients.pop().close()
        time.sleep(0.2)
        again = ControlClient(server.path)
        assert again.request("status")["ok"]
        again.close()
    finally:
        for c in clients:
            c.close()


def test_a_client_sending_too_fast_is_refused_then_served_again(server):
    c = ControlClient(server.path)
    try:
        replies = [c.request("status") for _ in range(300)]
        refused = [r for r in replies if not r["ok"]]
        assert refused and all("rate limited" in r["error"] for r in refused)
        assert sum(r["ok"] for r in replies) <= 2 * control.COMMANDS_PER_S + 20
        time.sleep(0.5)
        assert c.request("status")["ok"]
        assert server.refused["rate"] == len(refused)
    finally:
        c.close()


def test_a_client_that_never_reads_is_dropped(server, monkeypatch):
    monkeypatch.setattr(control, "MAX_UNREAD", 1000)
    monkeypatch.setattr(control, "COMMANDS_PER_S", 1e6)
    c = ControlClient(server.path)
    c.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    try:
        for i in range(20_000):
            try:
                c.send({"cmd": "status", "id": i, "pad": "x"})
            except OSError:
                break
        deadline = time.monotonic() + 5
        while server.refused["unread"] == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert server.refused["unread"] == 1 and not server.clients
    finally:
        c.close()


def test_commands_that_change_the_appliance_are_logged_with_their_sender(server, caplog):
    c = ControlClient(server.path)
    try:
        with caplog.at_level(logging.INFO, logger="boomstate.control"):
            c.request("set_sensors", sensors="all")
            c.request("status")
            for junk in ("nope", 7, None, b"status", "[" * 50):  # not logged (the appliance
                c.request(junk)  # refuses them): a fuzzing client would fill the journal
    finally:
        c.close()
    lines = [r.getMessage() for r in caplog.records]
    assert lines == [f"control: 'set_sensors' from pid {os.getpid()} uid {os.getuid()}"]


def test_the_listening_socket_rests_when_no_file_is_left(server, monkeypatch):
    """accept failing with EMFILE leaves the connection queued and the socket readable: the
    server takes it off the selector for a while instead of spinning, then serves again."""
    import errno

    real = socket.socket.accept
    fails = {"n": 0}

    def accept(sock):
        if fails["n"] < 1:
            fails["n"] += 1
            raise OSError(errno.EMFILE, "Too many open files")
        return real(sock)

    monkeypatch.setattr(socket.socket, "accept", accept)
    c = ControlClient(server.path)
    try:
        t0 = time.monotonic()
        assert c.request("status")["ok"]
        assert time.monotonic() - t0 >= control.ACCEPT_REST_S * 0.8 and fails["n"] == 1
    finally:
        c.close()


def test_a_command_answered_later_leaves_the_socket_serving_the_others(tmp_path):
    """A handler that gives a Future (set_observer's build): its client gets the reply when
    the work is done, and every other client is served meanwhile."""
    import threading
    from concurrent.futures import Future

    work: Future = Future()

    def command(m):
        if m["cmd"] == "set_observer":
            return work
        return {"done": True}

    srv = ControlServer(tmp_path / "c.sock", snapshot=lambda: None, command=command)
    srv.start()
    slow, other = ControlClient(srv.path), ControlClient(srv.path)
    try:
        got = {}
        t = threading.Thread(target=lambda: got.update(slow.request("set_observer",
                                                                     observer="pf")))
        t.start()
        time.sleep(0.2)
        assert not got  # still building
        t0 = time.monotonic()
        assert other.request("status")["ok"] and time.monotonic() - t0 < 0.5
        work.set_result({"observer": "pf", "particles": 256})
        t.join(5)
        assert got["ok"] and got["cmd"] == "set_observer" and got["particles"] == 256
        failing: Future = Future()
        srv.command = lambda m: failing
        failing.set_exception(ValueError("particle count must be in [16, 2048]"))
        r = other.request("set_observer", observer="pf")
        assert not r["ok"] and "particle count" in r["error"]
    finally:
        slow.close()
        other.close()
        srv.close()
