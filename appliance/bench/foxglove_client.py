"""A Foxglove WebSocket client for `boomstate bench --live --foxglove`: subscribes to every
channel the appliance advertises and reads (counting, discarding) until stopped, as a
Foxglove window would. It needs the ``websockets`` package (a dev extra)."""

from __future__ import annotations

import json
import threading
import time

SUBPROTOCOL = "foxglove.sdk.v1"


class FoxgloveClient:
    def __init__(self, port: int, host: str = "127.0.0.1", timeout: float = 30.0,
                 topics: list[str] | None = None):
        from websockets.sync.client import connect

        t0 = time.monotonic()
        while True:  # the server starts with the appliance: wait for it
            try:
                self.ws = connect(f"ws://{host}:{port}", subprotocols=[SUBPROTOCOL],
                                  open_timeout=5)
                break
            except OSError:
                if time.monotonic() - t0 > timeout:
                    raise
                time.sleep(0.2)
        self.messages = self.bytes = 0
        self.topics = set(topics) if topics else None
        self.channels: list[dict] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="foxglove-client", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                m = self.ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            except Exception:  # noqa: BLE001 (the server went away: the run is over)
                return
            if isinstance(m, str):
                msg = json.loads(m)
                if msg.get("op") == "advertise":
                    chans = [c for c in msg["channels"]
                             if self.topics is None or c["topic"] in self.topics]
                    self.channels += chans
                    self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                        {"id": c["id"], "channelId": c["id"]} for c in chans]}))
            else:
                self.messages += 1
                self.bytes += len(m)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.ws.close()


def main() -> None:
    """``python -m appliance.bench.foxglove_client PORT``: a client in a process of its own
    (the benchmark's sender must not share a GIL with it) until SIGTERM; then one JSON line
    of what it got."""
    import os
    import signal
    import sys

    os.nice(10)  # a window on another machine, in the field: here it must not take a core first
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    client = FoxgloveClient(int(sys.argv[1]), topics=sys.argv[2].split(",")
                            if len(sys.argv) > 2 else None)
    sys.stdout.write("subscribing\n")
    sys.stdout.flush()
    stop.wait()
    client.close()
    sys.stdout.write(json.dumps({"messages": client.messages, "bytes": client.bytes}) + "\n")


if __name__ == "__main__":
    main()
