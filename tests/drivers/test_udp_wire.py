"""The UDP wire format: round trips, limits, and a fuzzed decoder that only ever raises
WireError."""

import math

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from appliance.core.channels import CHANNELS
from drivers.udp.wire import MAX_BATCH, MAX_DATAGRAM, WireError, decode, encode

T = np.zeros(MAX_BATCH, np.int64)
V = np.zeros((MAX_BATCH, len(CHANNELS)))


def test_one_sample_round_trips_exactly_with_absent_channels():
    row = [1.0312, math.nan, 0.012, -0.31, 9.1e6, 3.0e6, 3.0e6, 4.4e6]
    seq, k, bad = decode(encode(1234, 1_234_000_000, row), T, V)
    assert (seq, k, bad, int(T[0])) == (1234, 1, 0, 1_234_000_000)
    np.testing.assert_array_equal(V[0], row)


def test_a_batch_round_trips_and_numbers_its_samples_from_seq():
    rng = np.random.default_rng(1)
    vals = rng.normal(size=(MAX_BATCH, len(CHANNELS)))
    vals[3, 2] = np.nan
    t = [10**9 + i * 10**6 for i in range(MAX_BATCH)]
    seq, k, bad = decode(encode(77, t, vals), T, V)
    assert (seq, k, bad) == (77, MAX_BATCH, 0)
    np.testing.assert_array_equal(T[:k], t)
    np.testing.assert_array_equal(V[:k], vals)


def test_single_floats_decode_to_the_float32_values():
    row = np.random.default_rng(2).normal(size=len(CHANNELS))
    data = encode(1, 5, row, single_float=True)
    assert len(data) < len(encode(1, 5, row))
    decode(data, T, V)
    np.testing.assert_array_equal(V[0], row.astype(np.float32))


@pytest.mark.parametrize("value", [math.inf, -math.inf, math.nan, 1e300, -2e9])
def test_an_unusable_number_makes_its_channel_absent_and_is_counted(value):
    data = msgpack.packb({"seq": 1, "t_ns": 5, "s1": value, "gyro1": 0.5})
    _, _, bad = decode(data, T, V)
    assert math.isnan(V[0, 0]) and V[0, 2] == 0.5
    assert bad == 1


@pytest.mark.parametrize("msg, problem", [
    ({"t_ns": 5}, "seq"),
    ({"seq": -1, "t_ns": 5}, "seq"),
    ({"seq": 2**63, "t_ns": 5}, "seq"),
    ({"seq": 1.0, "t_ns": 5}, "seq"),
    ({"seq": True, "t_ns": 5}, "seq"),
    ({"seq": 1, "t_ns": -5}, "t_ns"),
    ({"seq": 1, "t_ns": 2**62}, "t_ns"),
    ({"seq": 1, "t_ns": "5"}, "t_ns"),
    ({"seq": 1, "t_ns": 5, "s1": "1.0"}, "'s1'"),
    ({"seq": 1, "t_ns": 5, "p1a": [1.0]}, "'p1a'"),
    ({"seq": 1, "t_ns": []}, "1 to 64"),
    ({"seq": 1, "t_ns": list(range(65))}, "1 to 64"),
    ({"seq": 1, "t_ns": [1, 2], "s1": [1.0]}, "array of 2"),
    ({"seq": 2**63 - 1, "t_ns": [1, 2]}, "run past"),
    ({"seq": 1, "t_ns": 5, "v": 2}, "version"),
])
def test_malformed_datagrams_name_the_problem(msg, problem):
    with pytest.raises(WireError, match=problem):
        decode(msgpack.packb(msg), T, V)


@pytest.mark.parametrize("data", [b"", b"\xc1", b"\x93\x01\x02\x03", msgpack.packb(5),
                                  msgpack.packb({1: 2}), b"\x81\xa3seq",
                                  msgpack.packb({"seq": 1}) + b"x",
                                  b"\x00" * (MAX_DATAGRAM + 1)])
def test_garbage_is_a_wire_error(data):
    with pytest.raises(WireError):
        decode(data, T, V)


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_never_raise_anything_but_wire_error(data):
    try:
        decode(data, T, V)
    except WireError:
        pass


values = st.one_of(st.none(), st.floats(), st.integers(-2**63, 2**64 - 1), st.text(max_size=3),
                   st.booleans(), st.lists(st.floats(), max_size=3))


@settings(max_examples=400, deadline=None)
@given(st.dictionaries(st.sampled_from(("seq", "t_ns", *CHANNELS, "v", "x")), values))
def test_random_maps_decode_or_raise_wire_error(m):
    try:
        seq, k, bad = decode(msgpack.packb(m), T, V)
    except WireError:
        return
    assert k == 1 and 0 <= seq < 2**63 and 0 <= bad <= len(CHANNELS)
    assert np.all(np.isnan(V[0]) | (np.abs(V[0]) <= 1e9))
