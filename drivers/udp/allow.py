"""Which senders the UDP source accepts: addresses and networks, compared as parsed addresses.

An entry is an address ("10.0.0.7", "::1") or a network ("10.0.0.0/24", "fd00::/8"). A sender
matches by its parsed address, so the forms a socket may report for one host match alike: an
IPv4 sender seen on a dual-stack socket as "::ffff:10.0.0.7" matches "10.0.0.7", and "0::1"
matches "::1". Comparing the strings let both through as strangers.
"""

from __future__ import annotations

import ipaddress

#: decisions remembered per sender string, at most: the addresses of a plant network are few,
#: a flood of forged ones must not grow the memory
CACHE_MAX = 1024


def parse_networks(entries: list[str] | tuple[str, ...]) -> tuple:
    """The entries as networks; ValueError naming the first one that is neither an address
    nor a network."""
    out = []
    for e in entries:
        try:
            out.append(ipaddress.ip_network(str(e).strip().strip("[]"), strict=False))
        except ValueError:
            raise ValueError(f"{e!r} is not an IP address or network (e.g. 10.0.0.7, "
                             "10.0.0.0/24, ::1)") from None
    return tuple(out)


class SenderFilter:
    """``allowed(sender)`` for the networks of ``entries``."""

    def __init__(self, entries: list[str] | tuple[str, ...]):
        self.networks = parse_networks(entries)
        self._seen: dict[str, bool] = {}

    def allowed(self, sender: str) -> bool:
        hit = self._seen.get(sender)
        if hit is None:
            hit = self._match(sender)
            if len(self._seen) < CACHE_MAX:
                self._seen[sender] = hit
        return hit

    def _match(self, sender: str) -> bool:
        try:
            ip = ipaddress.ip_address(sender.split("%", 1)[0])  # no IPv6 zone index
        except ValueError:
            return False
        forms = [ip]
        if ip.version == 6 and ip.ipv4_mapped is not None:
            forms.append(ip.ipv4_mapped)
        return any(f.version == n.version and f in n for f in forms for n in self.networks)
