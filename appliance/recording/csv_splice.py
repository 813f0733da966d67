"""CSV lines from two JSON number blocks: the fast path of the estimate writer.

orjson prints a 2-D numpy array as ``[[a,b],[c,d]]`` with every float in its shortest exact
form (NaN as ``null``, left out here: an empty cell). Row ends are found with numpy; a numba
kernel (a pure function of byte arrays) copies each row of the integer block, a comma, the
row of the float block and a newline.
"""

import numpy as np
import orjson

from appliance.core.jit import standalone_kernel

CLOSE = 93  # ']'
NULL_N = 110  # 'n', which starts "null" and nothing else in a block of numbers


@standalone_kernel
def splice_rows(ints, int_ends, floats, float_ends, nulls, out):
    """Write one CSV line per row into out, leaving out the "null" at each position of nulls
    (ascending); returns the bytes written."""
    w, a, c, z = 0, 2, 2, 0  # both blocks start with "[["
    for r in range(int_ends.shape[0]):
        b, d = int_ends[r], float_ends[r]
        out[w:w + b - a] = ints[a:b]
        w += b - a
        out[w] = 44  # ','
        w += 1
        k = c
        while z < nulls.shape[0] and nulls[z] < d:
            out[w:w + nulls[z] - k] = floats[k:nulls[z]]
            w += nulls[z] - k
            k = nulls[z] + 4
            z += 1
        out[w:w + d - k] = floats[k:d]
        w += d - k
        out[w] = 10  # '\n'
        w += 1
        a, c = b + 3, d + 3  # past "],["
    return w


def _block(array: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    text = orjson.dumps(array, option=orjson.OPT_SERIALIZE_NUMPY)
    buf = np.frombuffer(text, np.uint8)
    return buf, np.flatnonzero(buf == CLOSE)[:-1]  # the last ']' closes the outer list


def csv_body(int_block: np.ndarray, float_block: np.ndarray,
             out: np.ndarray | None = None) -> np.ndarray:
    """The CSV lines (uint8) of two 2-D blocks with the same row count (integer columns
    first), in ``out`` when it is large enough (a view of it), else in a new array."""
    ints, int_ends = _block(int_block)
    floats, float_ends = _block(float_block)
    if int_ends.shape[0] != float_ends.shape[0]:
        raise ValueError("the blocks have different row counts")
    nulls = np.flatnonzero(floats == NULL_N)
    size = ints.shape[0] + floats.shape[0] + 2 * int_ends.shape[0]
    if out is None or out.shape[0] < size:
        out = np.empty(size, np.uint8)
    return out[:splice_rows(ints, int_ends, floats, float_ends, nulls, out)]


#: rows printed at a time: the pieces stay in the CPU's caches and reuse the same memory
#: (fresh pages cost more than the printing on a small machine)
PIECE_ROWS = 2048


def write_lines(fh, int_block: np.ndarray, float_block: np.ndarray) -> None:
    """Write the CSV lines of the two blocks to a binary file, a piece of rows at a time."""
    out = None
    for a in range(0, int_block.shape[0], PIECE_ROWS):
        lines = csv_body(int_block[a:a + PIECE_ROWS], float_block[a:a + PIECE_ROWS], out)
        out = lines.base  # the buffer the lines are a view of: reused for the next piece
        fh.write(lines)


def warm() -> None:
    """Load the kernel with the writer's argument types (see mcap_scan.warm)."""
    csv_body(np.zeros((1, 1), np.int64), np.full((1, 1), np.nan))
