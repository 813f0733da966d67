"""jit.borrow: arrays without their reference counts are the same arrays to a kernel."""

import sys

import numba
import numpy as np

from appliance.core.jit import borrow


@numba.njit(cache=False)
def _scaled_sum(a, b, out):
    a, b, out = borrow((a, b, out))
    row = a[1]  # a view of a borrowed array (no count either)
    for i in range(out.shape[0]):
        out[i] = 2.0 * row[i] + b[i]
    return out.sum()


@numba.njit(cache=False)
def _shapes(a):
    (c,) = borrow((a,))
    return c.shape[0], c.shape[1], c.strides[0], c.strides[1], c.ctypes.data


def test_a_borrowed_array_reads_and_writes_the_callers_data():
    a = np.arange(12.0).reshape(3, 4)
    b = np.array([1.0, -1.0, 0.5, 0.0])
    out = np.zeros(4)
    total = _scaled_sum(a, b, out)
    np.testing.assert_array_equal(out, 2.0 * a[1] + b)  # written where the caller sees it
    assert total == out.sum()


def test_a_borrowed_view_keeps_its_shape_strides_and_data():
    base = np.zeros((6, 10))
    v = base[1::2, ::3]  # not contiguous: strides of its own
    rows, cols, s0, s1, data = _shapes(v)
    assert (rows, cols) == v.shape
    assert (s0, s1) == v.strides
    assert data == v.ctypes.data


def test_borrowing_takes_or_leaves_no_reference_of_the_callers_arrays():
    # a count taken and not given back leaks the array; one given back and not taken frees it
    # under the caller (its Python reference count falls with it)
    a = np.arange(12.0).reshape(3, 4)
    b, out = np.ones(4), np.zeros(4)
    _scaled_sum(a, b, out)
    before = [sys.getrefcount(x) for x in (a, b, out)]
    for _ in range(1000):
        _scaled_sum(a, b, out)
    assert [sys.getrefcount(x) for x in (a, b, out)] == before
    np.testing.assert_array_equal(a, np.arange(12.0).reshape(3, 4))
    np.testing.assert_array_equal(out, 2.0 * a[1] + 1.0)
