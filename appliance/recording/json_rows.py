"""Reading the recordings' JSON messages straight into arrays: the fast path of the reader.

A recording's messages are flat JSON objects written by ``appliance.recording.json_mcap``
(orjson: no spaces, the schema's keys in order, numbers or null). The kernel here reads a run
of them,
``{"t_ns":0,"seq":0,"s1":1.01855,...},{...}``, into an int64 and a float64 table without making a
Python object per number. Anything else (spaces, another key order, a string, a number of more
than 19 significant digits, a subnormal) makes it give up, and the reader falls back to the
general JSON parser, which also names the message and field of an error.

Decimal to binary is exact (the nearest double, ties to even, as Python's ``float()``): numbers
of up to 15 significant digits and a power of ten within 1e±22 take Clinger's fast path (both
factors are exact doubles, so one IEEE multiply or divide rounds correctly); the rest take the
Eisel-Lemire algorithm (a 64x128-bit product with a truncated power of five), which is exact for
every decimal of up to 19 digits (Mushtak and Lemire, "Fast number parsing without fallback",
2023). Subnormal results are left to the fallback.
"""

import math
import os
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from appliance.core.jit import kernel, standalone_kernel

SMALLEST_POW10, LARGEST_POW10 = -342, 308


def _pow5_table() -> np.ndarray:
    """5**q for q in [-342, 308], normalised to 128 bits with the top bit set (truncated for
    q >= 0, one above the floor of the reciprocal for q < 0), as (high, low) uint64 pairs."""
    words = []
    for q in range(SMALLEST_POW10, 0):
        p5 = 5 ** -q
        z = p5.bit_length() if p5 & (p5 - 1) else p5.bit_length() - 1  # 2**z >= p5
        if q >= -27:
            c = 2 ** (z + 127) // p5 + 1
        else:
            c = 2 ** (2 * z + 128) // p5 + 1
            while c >= 1 << 128:
                c //= 2
        words.append(c)
    for q in range(0, LARGEST_POW10 + 1):
        p5 = 5 ** q
        while p5 < 1 << 127:
            p5 *= 2
        while p5 >= 1 << 128:
            p5 //= 2
        words.append(p5)
    out = np.empty(2 * len(words), np.uint64)
    for i, c in enumerate(words):
        out[2 * i], out[2 * i + 1] = c >> 64, c & (2**64 - 1)
    return out


POW5 = _pow5_table()
POW10 = np.array([10.0 ** k for k in range(23)])  # exact doubles; numba freezes globals

U1 = np.uint64(1)
M32 = np.uint64(0xFFFFFFFF)
ALL_ONES = np.uint64(0xFFFFFFFFFFFFFFFF)
PRECISION_MASK = np.uint64(0xFFFFFFFFFFFFFFFF >> 55)  # 52 mantissa bits + 3
HIDDEN = np.uint64(1 << 52)
INT_KIND, FLOAT_KIND = 0, 1
PARSE_THREADS = min(4, os.cpu_count() or 1)


@kernel
def _mul128(a, b):
    """(high, low) 64-bit words of the 128-bit product of two uint64."""
    s32 = np.uint64(32)
    a_lo, a_hi, b_lo, b_hi = a & M32, a >> s32, b & M32, b >> s32
    p0, p1, p2, p3 = a_lo * b_lo, a_lo * b_hi, a_hi * b_lo, a_hi * b_hi
    mid = (p0 >> s32) + (p1 & M32) + (p2 & M32)
    return p3 + (p1 >> s32) + (p2 >> s32) + (mid >> s32), (p0 & M32) | (mid << s32)


@standalone_kernel
def _clz(w):
    """Leading zero bits of a nonzero uint64 (a binary search)."""
    n = 0
    for step in (32, 16, 8, 4, 2, 1):
        if w >> np.uint64(64 - step) == 0:
            w <<= np.uint64(step)
            n += step
    return n


@standalone_kernel
def decimal_to_double(w, q, pow5):
    """w * 10**q (w: uint64 > 0, up to 19 digits) as the nearest double; returns (value, ok),
    ok False for a subnormal or an infinite result."""
    if q < SMALLEST_POW10:
        return 0.0, True
    if q > LARGEST_POW10:
        return np.inf, False
    lz = _clz(w)
    w = w << np.uint64(lz)
    i = 2 * (q - SMALLEST_POW10)
    hi, lo = _mul128(w, pow5[i])
    if hi & PRECISION_MASK == PRECISION_MASK:
        hi2, _ = _mul128(w, pow5[i + 1])
        lo = lo + hi2
        if hi2 > lo:
            hi += U1
    upper = hi >> np.uint64(63)
    shift = upper + np.uint64(9)
    mantissa = hi >> shift
    power2 = (((152170 + 65536) * q) >> 16) + 63 + np.int64(upper) - lz + 1023
    if power2 <= 0:
        return 0.0, False
    if lo <= U1 and -4 <= q <= 23 and mantissa & np.uint64(3) == U1:
        if (mantissa << shift) == hi:
            mantissa &= ~U1
    mantissa += mantissa & U1
    mantissa >>= U1
    if mantissa >= HIDDEN << U1:
        mantissa = HIDDEN
        power2 += 1
    if power2 >= 0x7FF:
        return np.inf, False
    return math.ldexp(np.float64(mantissa), power2 - 1075), True  # exact: 53 bits, normal


@standalone_kernel
def _number(data, p, n, pow5, want_int):
    """Parse the JSON number at data[p]; returns (int value, float value, end, ok)."""
    neg = p < n and data[p] == 45  # '-'
    if neg:
        p += 1
    if p >= n or not 48 <= data[p] <= 57:
        return 0, 0.0, p, False
    w, digits, q, exact_int = np.uint64(0), 0, 0, True
    if data[p] == 48:  # a leading 0 stands alone
        p += 1
        if p < n and 48 <= data[p] <= 57:
            return 0, 0.0, p, False
    else:
        while p < n and 48 <= data[p] <= 57:
            if digits == 19:
                return 0, 0.0, p, False
            w = w * np.uint64(10) + np.uint64(data[p] - 48)
            digits += 1
            p += 1
    if p < n and data[p] == 46:  # '.'
        exact_int = False
        p += 1
        if p >= n or not 48 <= data[p] <= 57:
            return 0, 0.0, p, False
        while p < n and 48 <= data[p] <= 57:
            if digits == 19:
                return 0, 0.0, p, False
            w = w * np.uint64(10) + np.uint64(data[p] - 48)
            if w > 0:
                digits += 1  # leading zeros of a fraction are not significant
            q -= 1
            p += 1
    if p < n and (data[p] == 101 or data[p] == 69):  # 'e' 'E'
        exact_int = False
        p += 1
        eneg = p < n and data[p] == 45
        if p < n and (data[p] == 45 or data[p] == 43):
            p += 1
        if p >= n or not 48 <= data[p] <= 57:
            return 0, 0.0, p, False
        e = 0
        while p < n and 48 <= data[p] <= 57:
            if e < 100000:
                e = e * 10 + (data[p] - 48)
            p += 1
        q += -e if eneg else e
    if want_int:
        limit = np.uint64(1 << 63) if neg else np.uint64((1 << 63) - 1)
        if not exact_int or w > limit:
            return 0, 0.0, p, False
        if neg:
            return -np.int64(w - U1) - 1, 0.0, p, True
        return np.int64(w), 0.0, p, True
    if w == 0:
        return 0, -0.0 if neg else 0.0, p, True
    if digits <= 15 and -22 <= q <= 22:
        x = np.float64(w)
        x = x * POW10[q] if q >= 0 else x / POW10[-q]
    else:
        x, ok = decimal_to_double(w, q, pow5)
        if not ok:
            return 0, 0.0, p, False
    return 0, -x if neg else x, p, True



@standalone_kernel
def parse_rows(data, keys, key_ends, kinds, ints, floats, pow5):
    """Read ``rows`` comma-separated flat JSON objects from data (uint8) into ints (rows, i)
    and floats (rows, f): column j is named keys[key_ends[j-1]:key_ends[j]] (quoted, with the
    colon: ``"t_ns":``) and goes to the next free column of its kind (0 int, 1 float; null
    allowed for floats, as NaN). Returns -1 when all rows were read, else the row at which the
    input stopped matching (the caller falls back to the general parser)."""
    n, p = data.shape[0], 0
    for r in range(ints.shape[0]):
        if r > 0:
            if p >= n or data[p] != 44:  # ','
                return r
            p += 1
        if p >= n or data[p] != 123:  # '{'
            return r
        p += 1
        k0, ci, cf = 0, 0, 0
        for j in range(key_ends.shape[0]):
            if j > 0:
                if p >= n or data[p] != 44:
                    return r
                p += 1
            k1 = key_ends[j]
            if p + k1 - k0 > n:
                return r
            for b in range(k1 - k0):
                if data[p + b] != keys[k0 + b]:
                    return r
            p += k1 - k0
            k0 = k1
            if kinds[j] == INT_KIND:
                iv, _, p, ok = _number(data, p, n, pow5, True)
                if not ok:
                    return r
                ints[r, ci] = iv
                ci += 1
            else:
                if p + 4 <= n and data[p] == 110 and data[p + 1] == 117 \
                        and data[p + 2] == 108 and data[p + 3] == 108:  # 'null'
                    floats[r, cf] = np.nan
                    p += 4
                else:
                    _, fv, p, ok = _number(data, p, n, pow5, False)
                    if not ok:
                        return r
                    floats[r, cf] = fv
                cf += 1
        if p >= n or data[p] != 125:  # '}'
            return r
        p += 1
    return -1 if p == n else ints.shape[0]


def _groups(runs: list[tuple[int, bytes]], parts: int) -> list[tuple[int, int, bytes]]:
    """Contiguous groups of runs with about equal row counts: (first row, rows, text)."""
    total = sum(m for m, _ in runs)
    out, first, rows, texts = [], 0, 0, []
    for m, text in runs:
        texts.append(text)
        rows += m
        if first + rows >= total * (len(out) + 1) / parts:
            out.append((first, rows, b",".join(texts)))
            first, rows, texts = first + rows, 0, []
    if texts:
        out.append((first, rows, b",".join(texts)))
    return out


_pool: ThreadPoolExecutor | None = None
_pool_lock = threading.Lock()


def set_parse_threads(n: int) -> None:
    """The threads the reader parses on from now on (1: the caller's alone, for a process
    that runs one such task per core beside others, such as a fleet's worker)."""
    global PARSE_THREADS
    PARSE_THREADS = max(1, int(n))


def parallel(fn, items: list) -> list:
    """fn over items, in order, on a small pool of threads (for work that releases the GIL:
    numba kernels, zstd, zlib); in the caller's thread when there is one item."""
    global _pool
    if len(items) <= 1 or PARSE_THREADS == 1:
        return [fn(x) for x in items]
    with _pool_lock:
        if _pool is None:
            _pool = ThreadPoolExecutor(max_workers=PARSE_THREADS,
                                       thread_name_prefix="boomstate-reader")
    return list(_pool.map(fn, items))


class RowReader:
    """Reads one topic's JSON objects (the fields of ``dtype``, int64 and float64 only,
    written in its field order) into an int and a float table, then a structured array."""

    def __init__(self, dtype: np.dtype):
        self.dtype = dtype
        self.kinds = np.array([INT_KIND if dtype[c].kind == "i" else FLOAT_KIND
                               for c in dtype.names], np.int64)
        quoted = [f'"{c}":'.encode() for c in dtype.names]
        self.keys = np.frombuffer(b"".join(quoted), np.uint8)
        self.key_ends = np.cumsum([len(k) for k in quoted]).astype(np.int64)
        self.n_int = int((self.kinds == INT_KIND).sum())

    def tables(self, rows: int) -> tuple[np.ndarray, np.ndarray]:
        return (np.empty((rows, self.n_int), np.int64),
                np.empty((rows, len(self.kinds) - self.n_int), np.float64))

    def parse(self, data: np.ndarray, ints: np.ndarray, floats: np.ndarray) -> bool:
        """data (uint8): exactly len(ints) comma-separated objects; False if not in form."""
        return parse_rows(data, self.keys, self.key_ends, self.kinds, ints, floats,
                          POW5) == -1

    def rows(self, ints: np.ndarray, floats: np.ndarray) -> np.ndarray:
        out = np.empty(ints.shape[0], dtype=self.dtype)
        ci = cf = 0
        for c, kind in zip(self.dtype.names, self.kinds, strict=True):
            if kind == INT_KIND:
                out[c] = ints[:, ci]
                ci += 1
            else:
                out[c] = floats[:, cf]
                cf += 1
        return out


def read_rows(runs: list[tuple[int, bytes]], dtype: np.dtype) -> np.ndarray | None:
    """Runs of (message count, comma-separated JSON objects of the fields of ``dtype``) into
    one structured array, on up to PARSE_THREADS threads; None when the text is not in
    RowReader's exact form."""
    reader = RowReader(dtype)
    ints, floats = reader.tables(sum(m for m, _ in runs))

    def parse(group: tuple[int, int, bytes]) -> bool:
        a, m, text = group
        return reader.parse(np.frombuffer(text, np.uint8), ints[a:a + m], floats[a:a + m])

    parts = PARSE_THREADS if ints.shape[0] >= 2000 else 1
    if not all(parallel(parse, _groups(runs, parts))):
        return None
    return reader.rows(ints, floats)


def warm() -> None:
    """Load the kernel with the reader's argument types (see mcap_scan.warm)."""
    read_rows([(1, b'{"t":0,"x":null}')], np.dtype([("t", np.int64), ("x", np.float64)]))
