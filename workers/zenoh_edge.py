"""The worker's Zenoh edge (docs/design.md §2.1): its session, a client of the coordinator, and
:class:`WorkerEdge`, the plain calls the worker loop (worker.py) makes over it."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple

import zenoh

from bfc.common import zenoh_sessions


def worker_config(connect: str, config_file: Path | None = None) -> zenoh.Config:
    """A client connecting to ``connect`` (after the optional file's settings), multicast off;
    ConfigurationError if a certificate or credentials file the file names is missing (which
    zenoh would report only as 'Unable to connect', again and again)."""
    config = zenoh_sessions.session_config("client", connect, config_file)
    zenoh_sessions.check_named_files(config, config_file)
    return config


def open_session(config: zenoh.Config, connect: str) -> zenoh.Session:
    # Zenoh's own log, only if RUST_LOG asks for it: RUST_LOG=zenoh=warn says why a TLS
    # coordinator refused this worker ("received fatal alert: UnknownCA"), which the
    # error of zenoh.open does not.
    zenoh.try_init_log_from_env()
    return zenoh_sessions.open_session(config, f"cannot connect to {connect}")


class Answer(NamedTuple):
    """One reply to a query, as plain bytes: ``ok`` the answer's payload, or ``error`` the
    payload of an error reply (the coordinator's refusal, or Zenoh's own text)."""

    ok: bytes | None
    error: bytes | None


class WorkerEdge:
    """What a worker does over Zenoh, in plain terms: see liveliness tokens, declare its own,
    ask a key and read the answers. workers/worker.py holds no Zenoh object but this."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session

    def token_keys(self, key: str, timeout: float = 1.0) -> list[str]:
        """The keys of the liveliness tokens alive on ``key`` (a wildcard)."""
        return [str(reply.ok.key_expr) for reply in self.session.liveliness().get(
            key, timeout=timeout) if reply.ok is not None]

    def declare_token(self, key: str) -> zenoh.LivelinessToken:
        """This worker's liveliness token on ``key`` (``undeclare()`` ends it)."""
        return self.session.liveliness().declare_token(key)

    def ask(self, key: str, payload: bytes, timeout: float) -> Iterator[Answer]:
        """The replies to ``get(key, payload)``, one by one as they come."""
        for reply in self.session.get(key, payload=payload, timeout=timeout):
            if reply.ok is not None:
                yield Answer(reply.ok.payload.to_bytes(), None)
            else:
                yield Answer(None, reply.err.payload.to_bytes() if reply.err else b"")
