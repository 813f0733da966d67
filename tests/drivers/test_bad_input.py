"""Sources under garbage (hypothesis and plain loops): nothing raises, everything is counted
and handed to the recorder, and every good sample between the garbage comes through."""

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from appliance.core.ring import SampleRing
from drivers.base import new_counters
from drivers.canbus.layout import load_layout
from drivers.canbus.source import CycleAssembler
from drivers.udp.allow import CACHE_MAX, SenderFilter
from drivers.udp.source import UdpSource
from drivers.udp.wire import encode

LAYOUT = load_layout()
VALS = [1.0, 1.5, 0.1, -0.2, 9e6, 3e6, 3e6, 4e6]

garbage = st.one_of(
    st.binary(max_size=200),
    # an oversized datagram, built from a few drawn bytes: drawn whole, 8 KB of them in a
    # list of eight ran past Hypothesis's data budget now and then and failed its health check
    st.builds(lambda n, head: (head * (n // len(head) + 1))[:n], st.integers(8193, 9000),
              st.binary(min_size=1, max_size=16)),
    st.builds(msgpack.packb, st.dictionaries(st.sampled_from(["seq", "t_ns", "s1", "gyro2"]),
                                             st.one_of(st.none(), st.text(max_size=4),
                                                       st.floats(), st.booleans(),
                                                       st.integers(-2**63, -1)))),
    st.builds(lambda d: d[: len(d) // 2], st.just(encode(5, 5, VALS))),
)


@settings(max_examples=150, deadline=None)
@given(st.lists(garbage, max_size=8), st.integers(1, 5))
def test_udp_garbage_between_good_samples(bad, every):
    ring = SampleRing(4096)
    raw = []
    src = UdpSource(ring, "127.0.0.1", 0, raw_sink=lambda t, d, peer: raw.append(d))
    try:
        sent = 0
        for k in range(40):
            src.handle(k, encode(k, k * 10**6, VALS), "127.0.0.1")
            sent += 1
            if k % every == 0:
                for d in bad:
                    src.handle(k, d, "127.0.0.1")
                    sent += 1
    finally:
        src.close()
    c = src.counters
    assert c["received"] == sent == len(raw)
    assert c["malformed"] == sent - 40  # no garbage here has a valid seq: none decodes
    assert [int(ring.seq[ring.slot(i)]) for i in range(len(ring))] == list(range(40))


def test_a_sender_not_allowed_is_counted_and_neither_decoded_nor_recorded():
    ring = SampleRing(16)
    raw = []
    src = UdpSource(ring, "127.0.0.1", 0, allow=["10.0.0.7"],
                    raw_sink=lambda t, d, peer: raw.append(d))
    try:
        src.handle(1, encode(1, 1, VALS), "127.0.0.1")
        src.handle(2, encode(2, 2, VALS), "10.0.0.7")
    finally:
        src.close()
    assert src.counters["rejected"] == 1 and len(ring) == 1 and len(raw) == 1
    assert src.counters["received"] == 2


@pytest.mark.parametrize("sender, ok", [
    ("10.0.0.7", True), ("::ffff:10.0.0.7", True), ("::ffff:a00:7", True),
    ("10.0.1.200", True), ("::ffff:10.0.1.200", True), ("0::1", True), ("::1", True),
    ("fe80::1%eth0", False), ("10.0.0.8", False), ("10.0.2.1", False), ("::2", False),
    ("", False), ("not-an-address", False)])
def test_senders_are_matched_as_addresses_and_networks_in_any_form(sender, ok):
    """An allow-list of an address, a network and an IPv6 address: a sender matches in the
    forms a socket reports (IPv4-mapped IPv6 on a dual-stack socket, compressed IPv6)."""
    f = SenderFilter(["10.0.0.7", "10.0.1.0/24", "[::1]"])
    assert f.allowed(sender) is ok
    assert f.allowed(sender) is ok  # the remembered decision


def test_a_flood_of_forged_senders_does_not_grow_the_filter():
    f = SenderFilter(["10.0.0.7"])
    for i in range(3 * CACHE_MAX):
        assert not f.allowed(f"10.9.{i >> 8 & 255}.{i & 255}")
    assert len(f._seen) == CACHE_MAX and f.allowed("::ffff:10.0.0.7")


frames = st.one_of(
    st.tuples(st.integers(0x103, 0x7FF), st.binary(max_size=8)),        # unknown ids
    st.tuples(st.sampled_from(sorted(LAYOUT.frames)), st.binary(max_size=4)),  # too short
)


@settings(max_examples=150, deadline=None)
@given(st.lists(frames, max_size=6))
def test_can_garbage_between_good_cycles(bad):
    ring = SampleRing(1024)
    c = new_counters()
    a = CycleAssembler(LAYOUT, ring, c)
    for k in range(300):
        for fid in sorted(LAYOUT.frames):
            a.frame(k * 10**6, fid, LAYOUT.encode(fid, k & 0xFF, VALS))
            for f in bad:
                a.frame(k * 10**6, *f)
    assert len(ring) == 300 and c["incomplete"] == 0
    assert [int(ring.seq[ring.slot(i)]) for i in range(300)] == list(range(300))
    assert c["unknown"] + c["malformed"] == 900 * len(bad)
    assert not np.isnan(ring.values[ring.slot(299)]).any()


def test_with_a_key_only_datagrams_whose_tag_verifies_are_decoded_and_recorded(tmp_path):
    """HMAC-SHA256 (drivers.udp.auth): a signed datagram is decoded; one unsigned, signed
    with another key, cut short or changed in one byte is counted as rejected, never decoded
    nor recorded; a replay of the recording (tagged, no key) decodes what was accepted."""
    from appliance.core.errors import ConfigError
    from drivers.udp.auth import load_key, sign
    from drivers.udp.source import UdpDecoder

    key_file = tmp_path / "udp.key"
    key_file.write_bytes(bytes(range(32)))
    key = load_key(key_file)
    ring, raw = SampleRing(16), []
    src = UdpSource(ring, "127.0.0.1", 0, key=key,
                    raw_sink=lambda t, d, peer: raw.append(d))
    good = sign(key, encode(1, 1, VALS))
    changed = bytearray(sign(key, encode(2, 2, VALS)))
    changed[5] ^= 1
    try:
        src.handle(1, good, "10.0.0.7")
        src.handle(2, encode(2, 2, VALS), "10.0.0.7")  # not signed
        src.handle(3, sign(b"another key of 16+ b", encode(3, 3, VALS)), "10.0.0.7")
        src.handle(4, bytes(changed), "10.0.0.7")
        src.handle(5, good[:20], "10.0.0.7")
        src.handle(6, sign(key, encode(7, 7, VALS)), "10.0.0.7")
    finally:
        src.close()
    c = src.counters
    assert (c["received"], c["rejected"], c["malformed"], len(ring)) == (6, 4, 0, 2)
    assert raw == [good, sign(key, encode(7, 7, VALS))]
    replayed = UdpDecoder(SampleRing(16), tagged=True)
    for d in raw:
        replayed.handle(0, d, "10.0.0.7")
    assert replayed.counters["samples"] == 2 and replayed.counters["malformed"] == 0
    short = tmp_path / "short.key"
    short.write_bytes(b"abc")
    with pytest.raises(ConfigError, match="short.key: a UDP key needs at least 16 bytes"):
        load_key(short)
    with pytest.raises(ConfigError, match="cannot read the UDP key"):
        load_key(tmp_path / "none.key")
