"""A token bucket: ``rate`` events a second, in bursts of at most ``burst``."""

from __future__ import annotations

import time


class TokenBucket:
    def __init__(self, rate: float, burst: float):
        self.rate, self.burst = rate, burst
        self.tokens, self.refill_ns = burst, time.monotonic_ns()

    def allow(self) -> bool:
        """Take a token if one is there."""
        now = time.monotonic_ns()
        self.tokens = min(self.burst, self.tokens + (now - self.refill_ns) * 1e-9 * self.rate)
        self.refill_ns = now
        if self.tokens < 1.0:
            return False
        self.tokens -= 1.0
        return True
