"""The appliance as a systemd service: readiness, the watchdog, status lines, and logs about
bad input that do not flood the journal.

The watchdog is pinged from the estimation loop's own thread and only while the loop is
healthy: fed (a sample within ``require_input_s``, counted from start-up), keeping real
time (less than ``max_backlog_ms`` of input waiting), and with every supervised thread alive
(the control server's, the recorder's, a source's own). A loop that is stuck or starved of
input, or a thread that died, stops the pings, and systemd restarts the service. (A
recording that fails, a full disk say, is retried by the recorder itself and shown in the
status: a restart would not free the disk.)
"""

from __future__ import annotations

import logging
import time

from appliance.live.logs import RateLimitedCounterLog
from appliance.live.sdnotify import Notifier

log = logging.getLogger("boomstate")

#: source counters that mean bad input, logged at most once per 10 s each
BAD_INPUT = ("malformed", "unknown", "bad_values", "rejected", "overflows", "late")


class Watchdog:
    def __init__(self, notifier: Notifier, rate_hz: float, require_input_s: float,
                 max_backlog_ms: float):
        self.notifier = notifier
        self.period_ns = int(notifier.watchdog_s * 1e9 / 2)  # ping twice per period
        self.require_ns = int(require_input_s * 1e9)
        self.max_backlog = max(1, int(max_backlog_ms * 1e-3 * rate_hz))
        self.started_ns = time.monotonic_ns()
        self.next_ns = 0
        self.healthy, self.reason = True, ""
        self.pings = 0
        #: (name, alive()) of the threads that must stay alive (the runtime's supervise)
        self.threads: list[tuple[str, object]] = []

    def __call__(self, loop) -> None:
        now = time.monotonic_ns()
        if now < self.next_ns:
            return
        self.next_ns = now + (self.period_ns or 500_000_000)
        backlog = len(loop.ring) + len(loop.heap)
        fed_ns = max(loop.last_recv_ns, self.started_ns)
        dead = [name for name, alive in self.threads if not alive()]
        if dead:
            self.healthy, self.reason = False, f"the {dead[0]} thread has stopped"
        elif backlog > self.max_backlog:
            self.healthy, self.reason = False, f"{backlog} samples waiting"
        elif self.require_ns and now - fed_ns > self.require_ns:
            self.healthy, self.reason = False, f"no input for {(now - fed_ns) / 1e9:.0f} s"
        else:
            self.healthy, self.reason = True, ""
        if self.healthy and self.period_ns and self.notifier.notify("WATCHDOG=1"):
            self.pings += 1


class BadInputLog:
    """One rate-limited log per bad-input counter of a source."""

    def __init__(self, source, counters=None):
        self.source = source
        self.counters = counters or (lambda: source.counters)  # the appliance's, merged
        self.logs = {k: RateLimitedCounterLog(log, f"{source.name}: {k.replace('_', ' ')}")
                     for k in BAD_INPUT}

    def update(self, now_s: float) -> None:
        c = self.counters()
        reason = getattr(self.source, "last_error", "")
        for k, rl in self.logs.items():
            rl.update(c[k], now_s, reason if k == "malformed" else "")


def status_line(app) -> str:
    """What `systemctl status` shows: input rate, latency p99, drops, observer, recording."""
    r, t = app.rates, app.loop.times.summary()
    c = app.counters()
    drops = c["malformed"] + c["late"] + c["overflows"] + app.loop.stats["bad_time"]
    p99 = t["latency_p99_us"]
    obs = app.loop.observer
    rec = app.recorder.state() if app.recorder else None
    return (f"{r['input_rate_hz']:.0f} Hz in, latency p99 "
            + (f"{p99:.0f} us" if p99 == p99 else "-")
            + f", {drops} dropped, {getattr(obs, 'name', 'ukf')}"
            + (f", recording {rec['bytes'] / 1e6:.1f} MB" if rec and rec["recording"] else "")
            + (f", recording FAILED ({rec['failed']}), retrying" if rec and rec.get("failed")
               else ""))
