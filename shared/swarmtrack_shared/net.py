"""Network addresses: zenoh endpoints and the loopback test every "beyond loopback needs
allow_remote" rule uses (the bus, the API, the host files, the viewer bridges)."""

from __future__ import annotations

import ipaddress
import re

_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic)/(\[[0-9a-fA-F:]+\]|[A-Za-z0-9_.-]+):(\d{1,5})$")


def endpoint_host(endpoint: str) -> str | None:
    """The host of a zenoh endpoint (``tcp/127.0.0.1:7447`` -> ``127.0.0.1``, ``tcp/[::1]:7447``
    -> ``::1``); None when it is not an endpoint of that shape."""
    match = _ENDPOINT.match(endpoint)
    return match.group(2).strip("[]") if match else None


def is_loopback(host: str | None) -> bool:
    """Whether ``host`` is ``localhost`` or a loopback address. Any other name is not: it may
    resolve anywhere."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
