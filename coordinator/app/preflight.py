"""What ``bfc-coordinator start`` and ``resume`` check before they write or listen: that an
existing database file is sound (store/health.py), and whether the port they open lets any
host in (a warning, not an error).

A coordinator listening beyond this machine with neither a password nor mutual TLS (in clear,
or over TLS that accepts any client) lets every host that reaches the port join as a worker or
as a member (``join``): the coordinator verifies their
results (deploy/README.md, "What the coordinator checks anyway"), but they see the experiment
and take its work. One line says so, and points at TLS and passwords (deploy/README.md,
section 5). ``join`` and ``bfc-worker`` only connect, so they listen on nothing to warn about.
"""

from __future__ import annotations

from pathlib import Path

import typer

from bfc.common import endpoints, zenoh_sessions
from bfc.coordinator.store import health

SECURITY_SECTION = "deploy/README.md, section 5"


def check_database(db: Path, quiet: bool) -> None:
    """StorageError unless the existing file ``db`` is sound (SQLite's quick_check); a new
    or empty file passes. Says so first when the check will take a while (a large file)."""
    if not quiet and db.is_file() and db.stat().st_size > health.ANNOUNCED_BYTES:
        typer.echo(f"checking {db} ({db.stat().st_size / 2**30:.1f} GiB) with SQLite's "
                   "quick_check...", err=True)
    health.check_file(db)


def open_listener_warning(listen: str, encrypted: bool, mutual_tls: bool,
                          passwords: bool) -> str | None:
    """The one-line warning for a coordinator that listens on ``listen``, or None: on a
    loopback address, or when clients must show a password or (mutual TLS) a certificate.
    ``encrypted``: the endpoint is TLS (tls/, quic/); ``mutual_tls``: clients need a
    certificate of the configured CA; ``passwords``: usrpwd (or pubkey) authentication."""
    if endpoints.is_loopback(listen) or passwords or (encrypted and mutual_tls):
        return None
    how = ("encrypted, but with neither mutual TLS nor a password" if encrypted
           else "in clear (no TLS) and with no password")
    return (f"warning: listening on {listen} {how}: any host that reaches this port can join "
            f"as a worker or a member; see {SECURITY_SECTION} for TLS and passwords")


def listener_warning(listen: str, config) -> str | None:
    """:func:`open_listener_warning` for ``--listen`` and the session's Zenoh config (the
    ``--zenoh-config`` file's settings, coordinator/service/zenoh_edge.coordinator_config)."""
    return open_listener_warning(listen, endpoints.is_encrypted(listen),
                                 zenoh_sessions.requires_client_certificates(config),
                                 zenoh_sessions.checks_passwords(config))


def warn_if_open(listen: str, config) -> None:
    """Print :func:`listener_warning`'s line, if there is one (also with --quiet)."""
    warning = listener_warning(listen, config)
    if warning is not None:
        typer.echo(warning, err=True)
