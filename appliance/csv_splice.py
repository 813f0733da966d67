"""CSV lines from two JSON number blocks: the fast path of the estimate writer.

orjson prints a 2-D numpy array as ``[[a,b],[c,d]]`` with every float in its shortest exact
form (NaN as ``null``, turned into an empty cell here). Row ends are found with numpy; a numba
kernel (a pure function of byte arrays) copies each row of the integer block, a comma, the
row of the float block and a newline.
"""

import numba
import numpy as np
import orjson

import observers.kernels.jit  # noqa: F401  (the shared numba cache folder)

CLOSE = 93  # ']'


@numba.njit(cache=True, nogil=True)
def splice_rows(ints, int_ends, floats, float_ends, out):
    """Write one CSV line per row into out; returns the bytes written."""
    w, a, c = 0, 2, 2  # both blocks start with "[["
    for r in range(int_ends.shape[0]):
        b, d = int_ends[r], float_ends[r]
        out[w:w + b - a] = ints[a:b]
        w += b - a
        out[w] = 44  # ','
        w += 1
        out[w:w + d - c] = floats[c:d]
        w += d - c
        out[w] = 10  # '\n'
        w += 1
        a, c = b + 3, d + 3  # past "],["
    return w


def _block(array: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    text = orjson.dumps(array, option=orjson.OPT_SERIALIZE_NUMPY).replace(b"null", b"")
    buf = np.frombuffer(text, np.uint8)
    return buf, np.flatnonzero(buf == CLOSE)[:-1]  # the last ']' closes the outer list


def csv_body(int_block: np.ndarray, float_block: np.ndarray) -> bytes:
    """The CSV lines of two 2-D blocks with the same row count (integer columns first)."""
    ints, int_ends = _block(int_block)
    floats, float_ends = _block(float_block)
    if int_ends.shape[0] != float_ends.shape[0]:
        raise ValueError("the blocks have different row counts")
    out = np.empty(ints.shape[0] + floats.shape[0] + 2 * int_ends.shape[0], np.uint8)
    return out[:splice_rows(ints, int_ends, floats, float_ends, out)].tobytes()
