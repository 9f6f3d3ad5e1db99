"""Zenoh endpoint strings, checked before any session is opened (pure; no zenoh import)."""

from __future__ import annotations

import ipaddress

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


#: protocols whose traffic Zenoh encrypts with TLS (quic is TLS over UDP)
ENCRYPTED_PROTOCOLS = ("tls", "quic")


def endpoint_host(endpoint: str) -> str:
    """The host of ``PROTO/HOST:PORT``, without an IPv6 address's brackets."""
    address = endpoint.partition("/")[2]
    host = address.rpartition(":")[0]
    return host[1:-1] if host.startswith("[") and host.endswith("]") else host


def is_loopback(endpoint: str) -> bool:
    """Does ``endpoint`` listen on this machine only: 127.0.0.0/8, ::1 or localhost?"""
    host = endpoint_host(endpoint)
    if host.lower() == "localhost":
        return True
    try:
        address = ipaddress.ip_address(host.split("%")[0])  # fe80::1%eth0: the zone aside
    except ValueError:
        return False  # a host name: whatever it resolves to, it is not known to be local
    mapped = getattr(address, "ipv4_mapped", None)
    return (mapped or address).is_loopback


def is_encrypted(endpoint: str) -> bool:
    return endpoint.partition("/")[0] in ENCRYPTED_PROTOCOLS
