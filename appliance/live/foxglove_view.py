"""Live in Foxglove: the appliance's channels over the Foxglove WebSocket protocol
(foxglove-sdk), for `boomstate run --foxglove [HOST:]PORT` (loopback by default; off unless
asked).

The same topics, schemas and bytes as a recording (appliance.recording.recorder): samples and
estimates at 1 kHz, the 3D crane at 30 Hz, events (and as foxglove.Log), diagnostics.

The server runs in a process of its own. The loop only appends to a bounded deque, as it does
for the recorder, and a feeder thread sends what gathered every 20 ms down a pipe (one pickle
of the blocks' arrays); the encoding, the scene and the SDK's calls happen in the server's
process. Done on a thread of the appliance instead, that Python work took the GIL from the
estimator often enough to double its p99 latency (`boomstate bench --live --foxglove`).
"""

from __future__ import annotations

import collections
import json
import logging
import multiprocessing
import threading

import numpy as np

from appliance.core.errors import ConfigError

log = logging.getLogger("boomstate.foxglove")

#: the recording's topics served live (the raw frames stay in the recording)
LIVE_TOPICS = ("/samples", "/estimates", "/crane", "/crane/measured", "/events", "/log",
               "/diagnostics")
PERIOD_S = 0.02
MAX_QUEUED = 20_000
START_TIMEOUT_S = 60.0
#: the server process's niceness (the estimator's threads keep the default 0)
NICE = 10


class FoxgloveView:
    """The appliance's side: a Foxglove WebSocket server on ``host``:``port`` in a child
    process, fed with the loop's blocks and events."""

    def __init__(self, host: str, port: int, params_path: str | None = None,
                 rate_hz: float = 0.0):
        ctx = multiprocessing.get_context("spawn")  # numba's threads do not survive a fork
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=serve, args=(child, host, port, params_path, rate_hz),
                                name="boomstate-foxglove", daemon=True)
        self.proc.start()
        child.close()
        if not self.conn.poll(START_TIMEOUT_S):
            self.proc.kill()
            raise ConfigError(f"output.foxglove: the server on {host}:{port} did not start")
        reply = self.conn.recv()
        if "error" in reply:
            self.proc.join(5)
            raise ConfigError(f"output.foxglove: cannot serve on {host}:{port}: "
                              f"{reply['error']}")
        self.port = reply["port"]
        self.q: collections.deque = collections.deque()
        self.dropped = 0
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._feed, name="foxglove-feed", daemon=True)

    # ---- from the loop and the housekeeping (one deque append each) --------------------

    def put(self, kind: str, payload) -> None:
        if len(self.q) < MAX_QUEUED:
            self.q.append((kind, payload))
        else:  # the server's process is behind: drop and count, never grow
            self.dropped += 1

    def diagnostics(self, d: dict) -> None:
        self.put("diagnostics", d)

    # ---- the feeder -------------------------------------------------------------------

    def start(self) -> None:
        self._thread.start()
        log.info("Foxglove WebSocket server on port %d", self.port)

    def alive(self) -> bool:
        return self._thread.is_alive() and self.proc.is_alive()

    def _feed(self) -> None:
        while not self._stop.wait(PERIOD_S):
            if not self._send():
                log.error("the Foxglove server's process has ended; the live view is off")
                return
        self._send()

    def _send(self) -> bool:
        items = [self.q.popleft() for _ in range(len(self.q))]
        if not items:
            return self.proc.is_alive()
        try:
            self.conn.send(items)
        except (OSError, ValueError):  # the pipe is gone with the process
            return False
        self.sent += len(items)
        return True

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(5.0)
        try:
            self.conn.send(None)
        except (OSError, ValueError):
            pass
        self.proc.join(10)
        if self.proc.is_alive():
            self.proc.kill()
        self.conn.close()


def serve(conn, host: str, port: int, params_path: str | None, rate_hz: float = 0.0) -> None:
    """The server's process: start the server, say on which port (or why not), then publish
    what comes down the pipe until None. It runs niced: a view is best effort, and the
    scheduler then gives a core to the estimator first."""
    import os

    os.nice(NICE)
    try:
        pub = Publisher(host, port, params_path, rate_hz)
    except Exception as e:  # noqa: BLE001 (the reason goes to the parent, which reports it)
        conn.send({"error": str(e) or type(e).__name__})
        return
    conn.send({"port": pub.port})
    try:
        while (items := conn.recv()) is not None:
            for kind, payload in items:
                pub.publish(kind, payload)
    except EOFError:  # the appliance has gone
        pass
    finally:
        pub.server.stop()


class Publisher:
    """The Foxglove server and its channels; ``publish`` logs one queue item. rate_hz: the
    samples and estimates published at most this often (0: every one)."""

    def __init__(self, host: str, port: int, params_path: str | None, rate_hz: float = 0.0):
        import foxglove

        from appliance.recording.recorder import TOPICS, schema_record
        from appliance.recording.scene import CraneScene
        from observers.model.params import load_params

        self.ctx = foxglove.Context()
        self.server = foxglove.start_server(name="boomstate", host=host, port=port,
                                            context=self.ctx)
        self.port = self.server.port
        self.channels = {}
        for topic in LIVE_TOPICS:
            enc, schema, _ = TOPICS[topic]
            schema_enc, data = schema_record(topic)
            self.channels[topic] = foxglove.Channel(
                topic, schema=foxglove.Schema(name=schema, encoding=schema_enc, data=data),
                message_encoding=enc, context=self.ctx)
        self.scene = CraneScene(load_params(params_path))
        self.last_t_ns = 0
        self.period_ns = int(1e9 / rate_hz) if rate_hz > 0 else 0
        from appliance.recording.foxglove import log_message
        from appliance.recording.rows import encode_estimates, encode_samples

        self.encode = {"samples": encode_samples, "estimates": encode_estimates}
        self.log_message = log_message

    def publish(self, kind: str, payload) -> None:
        if kind in ("samples", "estimates"):
            t = payload["t_ns"].tolist()
            ch = self.channels[f"/{kind}"]
            if ch.has_sinks():  # nobody subscribed: no encoding either
                encode = self.encode[kind]
                rows = payload
                if self.period_ns:  # the first row of each period of sensor time
                    tick = payload["t_ns"] // self.period_ns
                    keep = np.flatnonzero(np.diff(tick, prepend=tick[0] - 1) != 0)
                    rows = {k: v[keep] for k, v in payload.items()}
                for ti, data in zip(rows["t_ns"].tolist(), encode(rows), strict=True):
                    ch.log(data, log_time=ti)
            if t:
                self.last_t_ns = t[-1]
            if kind == "samples":
                self.scene.samples(payload)
            else:
                for ts, scene, reading in self.scene.estimates(payload):
                    self.channels["/crane"].log(scene, log_time=ts)
                    self.channels["/crane/measured"].log(reading, log_time=ts)
        else:
            topic = "/events" if kind == "event" else "/diagnostics"
            self.channels[topic].log(json.dumps(payload, default=repr).encode(),
                                     log_time=self.last_t_ns)
            if kind == "event":
                self.channels["/log"].log(self.log_message(payload, self.last_t_ns),
                                          log_time=self.last_t_ns)
