"""Control fuzz: 20,000 random frames (any msgpack types, bytes, ext, deep nesting, huge and
non-finite numbers, unknown and known commands with wrong fields) at a running appliance fed
at 1 kHz. It keeps answering, its threads live, and every sample is estimated and recorded."""

import random
import threading
import time

from appliance.bench.fuzz import deep, frame
from appliance.core.framing import ControlClient
from appliance.recording.files import open_recording
from tests.appliance.live import UdpTo, appliance_here, send_paced, twin_samples

FRAMES = 20_000


def test_random_frames_never_stop_the_appliance_answering_and_recording(tmp_path):
    app, port = appliance_here(tmp_path)
    sock = str(tmp_path / "c.sock")
    s, vals = twin_samples(4000)
    sender = UdpTo(port)
    feeder = threading.Thread(target=send_paced, args=(sender, s, vals, 0, 4000),
                              kwargs={"batch": 4})
    r = random.Random(20261217)
    probe = ControlClient(sock)
    worst = 0.0
    try:
        feeder.start()
        fuzzers = [ControlClient(sock) for _ in range(8)]
        sent = dropped = 0
        while sent < FRAMES:
            for k, c in enumerate(fuzzers):  # through the socket: decode, limits, replies
                try:
                    if sent % 97:
                        c.send(frame(r))
                    else:
                        c.sock.sendall(deep(5000 if sent % 2 else 64))
                except OSError:  # the server closed it (a frame that is not a map): again
                    c.close()
                    fuzzers[k] = ControlClient(sock)
                    dropped += 1
                sent += 1
            for _ in range(8):  # and straight into the handler, past the rate limit
                m = frame(r)
                try:
                    app.command(m) if isinstance(m, dict) else None
                except (ValueError, TypeError):
                    pass
                sent += 1
            if sent % 400 < 16:
                t0 = time.monotonic()
                assert probe.request("snapshot")["ok"]
                worst = max(worst, time.monotonic() - t0)
        feeder.join(30)
        for c in fuzzers:
            try:
                c.sock.sendall(b"\xff\xff\xff\xff garbage")  # a broken frame: it is dropped
            except OSError:
                pass
            c.close()
        t0 = time.monotonic()
        snap = probe.request("snapshot")["snapshot"]
        worst = max(worst, time.monotonic() - t0)
        alive = {n: a() for n, a in app.watchdog.threads}
    finally:
        probe.close()
        app.stop()
        sender.close()
    assert all(alive.values()), alive
    assert dropped > 0  # non-map frames end their connection, and the others go on
    assert worst < 2.0, worst  # answering, not a latency figure: all of it shares one GIL
    assert snap["loop"]["processed"] == 4000 - snap["loop"]["waiting"]
    files = sorted((tmp_path / "r").glob("*.mcap"))
    samples = sum(len(open_recording(f).as_received().samples["seq"]) for f in files)
    assert samples == 4000  # every sample recorded, whatever the commands did


