"""Authenticated datagrams: HMAC-SHA256 with a shared key, for plant networks where anyone
could send to the appliance's port.

A signed datagram is the msgpack map (drivers.udp.wire) followed by the 32-byte tag
HMAC-SHA256(key, map). With ``[input] udp_key`` set, the source drops (and counts as
``rejected``) every datagram whose tag does not verify, before decoding it; the sequence rules
then take care of a genuine datagram sent again. The key file holds at least 16 bytes, e.g.
``head -c 32 /dev/urandom > /etc/boomstate/udp.key`` on the appliance and its sender alike.
"""

from __future__ import annotations

import hashlib
import hmac
from pathlib import Path

from appliance.core.errors import ConfigError

TAG_BYTES = 32
MIN_KEY_BYTES = 16


def load_key(path: str | Path) -> bytes:
    """The key in ``path``; ConfigError naming the file when it cannot be read or is short."""
    try:
        key = Path(path).read_bytes()
    except OSError as e:
        raise ConfigError(f"{path}: cannot read the UDP key: {e.strerror}") from None
    if len(key) < MIN_KEY_BYTES:
        raise ConfigError(f"{path}: a UDP key needs at least {MIN_KEY_BYTES} bytes, it has "
                          f"{len(key)} (e.g. head -c 32 /dev/urandom > {path})")
    return key


def sign(key: bytes, data: bytes) -> bytes:
    """The datagram ``data`` with its tag appended."""
    return data + hmac.new(key, data, hashlib.sha256).digest()


def verify(key: bytes, datagram: bytes) -> bytes | None:
    """The map of a datagram whose tag verifies, else None."""
    if len(datagram) <= TAG_BYTES:
        return None
    body, tag = datagram[:-TAG_BYTES], datagram[-TAG_BYTES:]
    good = hmac.new(key, body, hashlib.sha256).digest()
    return body if hmac.compare_digest(tag, good) else None
