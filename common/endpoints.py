"""Zenoh endpoint strings, checked before any session is opened (pure; no zenoh import)."""

from __future__ import annotations

from bfc.common.errors import ConfigurationError

_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
#: where a coordinator listens, and a status query asks, unless told otherwise
DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


def validate_endpoint(endpoint: str) -> str:
    """Return ``endpoint`` if it is ``PROTO/HOST:PORT``; raise ConfigurationError otherwise."""
    protocol, _, address = endpoint.partition("/")
    host, _, port = address.rpartition(":")
    if protocol not in _PROTOCOLS or not host:
        raise ConfigurationError(
            f"endpoint {endpoint!r} is not of the form tcp/HOST:PORT "
            f"(protocols: {', '.join(_PROTOCOLS)})"
        )
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigurationError(f"endpoint {endpoint!r} has no valid port (1..65535)")
    return endpoint
