"""The terminal UI for `boomstate bench --live --tui`: the real screen (tui.app) on a running
appliance, headless at 120x40 (Textual's headless driver lays out and renders every frame as
a terminal would, and writes nothing). On SIGTERM it prints one JSON line: the redraws it
made after the first from a snapshot and the seconds from that one to the last, for the
redraw rate; the bench takes its CPU time from /proc."""

from __future__ import annotations

import json
import signal
import sys
import time

SIZE = (120, 40)


def main(sock: str) -> None:
    from tui.app import BoomstateTui

    app = BoomstateTui(sock)
    t0 = time.monotonic()
    signal.signal(signal.SIGTERM, lambda *_: app.exit())
    sys.stdout.write("started\n")
    sys.stdout.flush()
    app.run(headless=True, size=SIZE)
    first, last = app.redrawn_s
    # the rate between the first screen drawn from a snapshot and the last
    sys.stdout.write(json.dumps({"redraws": max(app.redraws - 1, 0),
                                 "seconds": last - first if app.redraws > 1
                                 else time.monotonic() - t0}) + "\n")
    sys.stdout.flush()


if __name__ == "__main__":
    main(sys.argv[1])
