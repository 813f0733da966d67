"""The UDP wire format: one msgpack map per datagram, one sample or a batch of samples.

One sample::

    {"seq": 1234, "t_ns": 1234000000, "s1": 1.0312, "s2": 0.8871, "gyro1": 0.012,
     "gyro2": -0.31, "p1a": 9.1e6, "p1b": 3.0e6, "p2a": 3.0e6, "p2b": 4.4e6}

A batch holds the same keys with arrays: ``t_ns`` is an array of K timestamps, each channel an
array of K values, and ``seq`` the sequence number of the first sample (the others follow it
by one). Keys:

- ``seq``: int, 0 <= seq < 2^63, counts samples (not datagrams) from the sender's start.
- ``t_ns``: int (or array of int), the sensor's timestamp in ns, 0 <= t_ns < 2^62.
- ``s1``, ``s2`` [m] cylinder lengths, ``gyro1``, ``gyro2`` [rad/s], ``p1a`` .. ``p2b`` [Pa]:
  float (32 or 64 bit) or int; nil or a missing key means the channel is absent. A value that
  is not finite or beyond +-1e9 makes that channel absent and is counted (``bad_values``).
- ``v``: optional format version, 1.
- Other keys are ignored (room for later additions).

Limits: a datagram of at most 8192 bytes, a batch of 1 to 64 samples. Anything else (not
msgpack, not a map, a wrong type, arrays of unequal length) is malformed: the whole datagram is
dropped and counted.
"""

from __future__ import annotations

import math

import msgpack
import numpy as np

from appliance.core.channels import CHANNELS

MAX_DATAGRAM = 8192
MAX_BATCH = 64
MAX_SEQ = 2**63
MAX_T_NS = 2**62
MAX_ABS_VALUE = 1e9
VERSION = 1


class WireError(ValueError):
    """A datagram that does not follow the format; the message says what is wrong."""


def _int(x, name: str, hi: int) -> int:
    if type(x) is not int or not 0 <= x < hi:
        raise WireError(f"'{name}' must be an int in [0, {hi}), got {x!r}"[:120])
    return x


def _value(x, name: str) -> tuple[float, bool]:
    """(value, bad): NaN for absent; bad when a number was sent that cannot be used."""
    if x is None:
        return math.nan, False
    t = type(x)
    if t is float or t is int:
        v = float(x)
        if math.isfinite(v) and -MAX_ABS_VALUE <= v <= MAX_ABS_VALUE:
            return v, False
        return math.nan, True
    raise WireError(f"'{name}' must be a number or nil, got {t.__name__}")


def decode(data: bytes, out_t: np.ndarray, out_values: np.ndarray) -> tuple[int, int, int]:
    """Decode one datagram into out_t[:k] and out_values[:k, :] (NaN: absent).

    Returns (first sequence number, k samples, count of bad values); raises WireError.
    """
    if len(data) > MAX_DATAGRAM:
        raise WireError(f"datagram of {len(data)} bytes is over the {MAX_DATAGRAM} byte limit")
    try:
        m = msgpack.unpackb(data, raw=False, strict_map_key=True, max_array_len=MAX_BATCH + 1,
                            max_map_len=64, max_str_len=64, max_bin_len=0, max_ext_len=0)
    except (ValueError, msgpack.ExtraData, msgpack.FormatError, msgpack.StackError,
            TypeError) as e:
        raise WireError(f"not one msgpack object: {e}"[:120]) from None
    if type(m) is not dict:
        raise WireError(f"a datagram must be a map, got {type(m).__name__}")
    if "v" in m and m["v"] != VERSION:
        raise WireError(f"unknown format version {m['v']!r}"[:80])
    seq = _int(m.get("seq"), "seq", MAX_SEQ)
    t = m.get("t_ns")
    bad = 0
    if type(t) is list:
        k = len(t)
        if not 1 <= k <= MAX_BATCH:
            raise WireError(f"a batch holds 1 to {MAX_BATCH} samples, got {k}")
        if seq + k > MAX_SEQ:
            raise WireError("the batch's sequence numbers run past 2^63")
        for j in range(k):
            out_t[j] = _int(t[j], "t_ns", MAX_T_NS)
        for c, name in enumerate(CHANNELS):
            col = m.get(name)
            if col is None:
                out_values[:k, c] = math.nan
                continue
            if type(col) is not list or len(col) != k:
                raise WireError(f"'{name}' must be an array of {k} values like 't_ns'")
            for j in range(k):
                out_values[j, c], b = _value(col[j], name)
                bad += b
        return seq, k, bad
    out_t[0] = _int(t, "t_ns", MAX_T_NS)
    row = [m.get(name) for name in CHANNELS]
    for c in range(len(row)):  # the common case inline: a float in range
        x = row[c]
        if type(x) is float and -MAX_ABS_VALUE <= x <= MAX_ABS_VALUE:
            continue
        row[c], b = _value(x, CHANNELS[c])
        bad += b
    out_values[0] = row
    return seq, 1, bad


def encode(seq: int, t_ns, values, single_float: bool = False) -> bytes:
    """One datagram: a sample (t_ns an int, values a row of len(CHANNELS)) or a batch (t_ns a
    sequence of K ints, values K rows). NaN values are sent as nil."""
    if isinstance(t_ns, (int, np.integer)):
        row = [None if v != v else float(v) for v in values]
        m = {"seq": int(seq), "t_ns": int(t_ns), **dict(zip(CHANNELS, row, strict=True))}
    else:
        vals = np.asarray(values, dtype=np.float64)
        m = {"seq": int(seq), "t_ns": [int(x) for x in t_ns]}
        for c, name in enumerate(CHANNELS):
            m[name] = [None if v != v else v for v in vals[:, c].tolist()]
    return msgpack.packb(m, use_single_float=single_float)
