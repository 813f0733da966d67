"""A preallocated single-producer, single-consumer ring of samples.

The producer (a driver's receive thread) writes a row and then advances ``head``; the consumer
(the estimation loop) reads rows below ``head`` and then advances ``tail``. Each index has one
writer, and CPython's GIL orders the row write before the index store, so no lock is needed.
A full ring drops the new sample and counts an overflow: the loop is behind, and the newest
data would have to wait behind the backlog anyway. ``notify`` (when set) is called after each
push, so a consumer on another thread can sleep until data arrives.
"""

from __future__ import annotations

import numpy as np

from appliance.core.channels import CHANNELS

NCH = len(CHANNELS)


class SampleRing:
    """Rows: receive time (monotonic ns), sensor time (ns), sequence, channels (NaN: absent).

    ``capacity`` samples, allocated once.
    """

    def __init__(self, capacity: int = 4096):
        if capacity < 2:
            raise ValueError("a ring holds at least 2 samples")
        self.capacity = capacity
        self.recv_ns = np.zeros(capacity, np.int64)
        self.t_ns = np.zeros(capacity, np.int64)
        self.seq = np.zeros(capacity, np.int64)
        self.values = np.full((capacity, NCH), np.nan)
        self.head = 0  # written by the producer only
        self.tail = 0  # written by the consumer only
        self.overflows = 0
        self.notify = None  # called after every push (the consumer's wake-up), if set

    def push(self, recv_ns: int, t_ns: int, seq: int, values) -> bool:
        """Append one sample (values: NCH floats, NaN absent); False if the ring was full."""
        h = self.head
        if h - self.tail >= self.capacity:
            self.overflows += 1
            return False
        i = h % self.capacity
        self.recv_ns[i] = recv_ns
        self.t_ns[i] = t_ns
        self.seq[i] = seq
        self.values[i] = values
        self.head = h + 1
        if self.notify is not None:
            self.notify()
        return True

    def __len__(self) -> int:
        return self.head - self.tail

    def slot(self, k: int) -> int:
        """Array index of the k-th unread sample (k < len(self))."""
        return (self.tail + k) % self.capacity

    def release(self, n: int) -> None:
        """Mark the n oldest unread samples as consumed."""
        self.tail += n
