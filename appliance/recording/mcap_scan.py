"""Splitting MCAP chunk records in numba: the recording reader's inner loop.

A chunk's records are opcode (u8), length (u64), content. Message content: channel id (u16),
sequence (u32), log time (u64), publish time (u64), payload. The kernels find the records and
copy the payloads of one channel into a single buffer, comma-separated, ready for one JSON
parse. They are pure functions of arrays and live here, not in observers/, because they are
part of the file format.
"""

import numpy as np

from appliance.core.jit import standalone_kernel

OP_CHANNEL, OP_MESSAGE = 0x04, 0x05


@standalone_kernel
def scan_records(data, starts, ends, ops):
    """Record boundaries of a chunk's records: returns the count, or -1 if a record overruns."""
    pos, n, k = 0, data.shape[0], 0
    while pos < n:
        if pos + 9 > n:
            return -1
        length = 0
        for b in range(8):
            length |= np.int64(data[pos + 1 + b]) << (8 * b)
        end = pos + 9 + length
        if length < 0 or end > n or k >= starts.shape[0]:
            return -1
        ops[k] = data[pos]
        starts[k] = pos + 9
        ends[k] = end
        k += 1
        pos = end
    return k


@standalone_kernel
def gather_payloads(data, starts, ends, ops, count, channel, out):
    """Copy the payloads of ``channel``'s messages into out, comma-separated; returns
    (messages, bytes written), or (-1, 0) if a message record is too short."""
    w, m = 0, 0
    for k in range(count):
        if ops[k] != OP_MESSAGE:
            continue
        s = starts[k]
        if ends[k] - s < 22:
            return -1, 0
        if np.int64(data[s]) | (np.int64(data[s + 1]) << 8) != channel:
            continue
        if m > 0:
            out[w] = 44  # ','
            w += 1
        out[w:w + ends[k] - s - 22] = data[s + 22:ends[k]]
        w += ends[k] - s - 22
        m += 1
    return m, w


def warm() -> None:
    """Load both kernels (from the cache, or compile them) with the reader's argument types,
    so that the first file read does not pay for it."""
    data = np.frombuffer(bytes(9), np.uint8)  # one record with no content
    starts, ends, ops = np.empty(2, np.int64), np.empty(2, np.int64), np.empty(2, np.uint8)
    gather_payloads(data, starts, ends, ops, scan_records(data, starts, ends, ops), 0,
                    np.empty(9, np.uint8))
