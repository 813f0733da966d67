"""Column blocks as recorded: round trips at their stored precision, and the state CRC."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from appliance.recording.blocks import (
    ESTIMATE_COLUMNS,
    SAMPLE_COLUMNS,
    decode_block,
    decode_raw,
    encode_block,
    encode_raw,
    state_crc,
)


def sample_block(n, rng):
    return {"recv_ns": np.cumsum(rng.integers(0, 10**7, n)) + 10**15,
            "t_ns": np.arange(n) * 10**6, "seq": np.arange(n) + 5,
            "values": np.where(rng.random((n, 8)) < 0.1, np.nan, rng.normal(size=(n, 8)))}


def test_samples_round_trip_exactly():
    rng = np.random.default_rng(1)
    b = sample_block(100, rng)
    out = decode_block(encode_block(b, SAMPLE_COLUMNS), SAMPLE_COLUMNS)
    for k in b:
        np.testing.assert_array_equal(out[k], b[k])


def test_estimates_keep_float32_state_rounded_sigma_and_a_crc_of_the_full_state():
    rng = np.random.default_rng(2)
    n = 50
    P = rng.normal(size=(n, 4, 4))
    b = {"t_ns": np.arange(n) * 10**6, "seq": np.arange(n), "latency_us": rng.integers(0, 9e4, n),
         "compute_us10": rng.integers(0, 100, n), "x": rng.normal(size=(n, 4)),
         "sigma": rng.random((n, 4)) * 1e-3, "nis": rng.random(n) * 5,
         "flags": rng.integers(0, 30, n), "mask": rng.integers(0, 16, n), "P": P}
    out = decode_block(encode_block(b, ESTIMATE_COLUMNS), ESTIMATE_COLUMNS)
    np.testing.assert_array_equal(out["x"], b["x"].astype(np.float32))
    np.testing.assert_allclose(out["sigma"], b["sigma"], rtol=2.5e-4)
    np.testing.assert_array_equal(out["latency_us"], np.minimum(b["latency_us"], 65535))
    assert out["crc"] == state_crc(b["x"], P)
    x2 = b["x"].copy()
    x2[17, 2] = np.nextafter(x2[17, 2], 1)  # one ulp anywhere changes the CRC
    assert state_crc(x2, P) != out["crc"]


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 2**62), st.binary(max_size=100)), max_size=30),
       st.booleans())
def test_raw_batches_round_trip(rows, with_ids):
    ids = list(range(len(rows))) if with_ids else None
    peers = [f"10.0.0.{i}" for i in range(len(rows))]
    recv, frames, got_ids, got_peers = decode_raw(encode_raw(
        [r[0] for r in rows], [r[1] for r in rows], ids, peers))
    assert got_peers == peers
    assert recv.tolist() == [r[0] for r in rows] and frames == [r[1] for r in rows]
    assert (got_ids.tolist() if with_ids else got_ids) == ids
