"""Logging to stderr: with timestamps in a terminal, in the journal's style under systemd.

Under systemd (stderr is the journal stream named by $JOURNAL_STREAM) a line starts with its
syslog priority, ``<3>`` .. ``<7>``, which journald turns into the entry's level; the journal
adds its own timestamps.
"""

from __future__ import annotations

import logging
import os
import sys

PRIORITY = {logging.DEBUG: 7, logging.INFO: 6, logging.WARNING: 4, logging.ERROR: 3,
            logging.CRITICAL: 2}


class JournalFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        prio = PRIORITY.get(record.levelno, 6)
        text = super().format(record)
        return "\n".join(f"<{prio}>{line}" for line in text.splitlines())


def under_journal(stream=None) -> bool:
    """Whether ``stream`` (stderr) is connected to the journal ($JOURNAL_STREAM = dev:inode)."""
    stream = stream or sys.stderr
    js = os.environ.get("JOURNAL_STREAM", "")
    if not js:
        return False
    try:
        st = os.fstat(stream.fileno())
    except (OSError, ValueError):
        return False
    return js == f"{st.st_dev}:{st.st_ino}"


def setup_logging(level: int = logging.INFO) -> bool:
    """Configure the root logger for stderr; returns whether the journal style is used."""
    journal = under_journal()
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(JournalFormatter("%(name)s: %(message)s") if journal else
                         logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level)
    return journal


class RateLimitedCounterLog:
    """Logs how a counter grew at most once per ``every_s``: the first bad frame at once (with
    its reason), then one line per interval with how many more, never one line per frame."""

    def __init__(self, log: logging.Logger, what: str, every_s: float = 10.0):
        self.log, self.what, self.every_s = log, what, every_s
        self.reported = 0
        self.last_s = -1e18

    def update(self, count: int, now_s: float, reason: str = "") -> None:
        if count <= self.reported or now_s - self.last_s < self.every_s:
            return
        more = count - self.reported
        why = f"; last: {reason}" if reason else ""
        if self.reported == 0 and more == 1:
            self.log.warning("%s: 1%s", self.what, why)
        else:
            self.log.warning("%s: %d more (%d in all)%s", self.what, more, count, why)
        self.reported, self.last_s = count, now_s
