"""The loop's timing window and its percentiles."""

import numpy as np

from appliance.live.timing import StepTimes, percentiles


def test_the_timing_percentiles_are_numpys():
    """The snapshot's p50 / p99 (appliance.live.timing.percentiles, one partition) equal
    np.percentile's to the bit, on every size, with ties and a single value."""
    rng = np.random.default_rng(5)
    for n in (1, 2, 3, 7, 100, 999, 1000, 10_000):
        for _ in range(40):
            a = rng.integers(0, 10**7, n)
            assert percentiles(a, (50.0, 99.0)) == np.percentile(a, (50, 99)).tolist()
    ties = np.array([5, 5, 5, 9], dtype=np.int64)
    assert percentiles(ties, (50.0, 99.0)) == np.percentile(ties, (50, 99)).tolist()
    st = StepTimes(window=64)
    for k in range(100):  # the ring wrapped
        st.add(1000 * k, 2000 * k)
    s = st.summary()
    last = np.arange(36, 100)
    assert s["compute_p50_us"] == np.percentile(1000 * last, 50) / 1e3
    assert s["latency_p99_us"] == np.percentile(2000 * last, 99) / 1e3
