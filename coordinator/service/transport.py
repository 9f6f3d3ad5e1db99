"""Zenoh session set-up for the coordinator (DESIGN 2)."""

from __future__ import annotations

from pathlib import Path

import zenoh

from bfc.common import protocol, transport
from bfc.common.errors import ProtocolError


def coordinator_config(listen: str, config_file: Path | None = None) -> zenoh.Config:
    """A peer listening on ``listen`` (after the optional file's settings), multicast off."""
    return transport.session_config("peer", listen, config_file)


def open_session(config: zenoh.Config, listen: str) -> zenoh.Session:
    return transport.open_session(
        config,
        f"cannot listen on {listen} (is another coordinator using that port? "
        "choose another with --listen)",
    )


def query_status(connect: str, timeout: float) -> list[dict]:
    """Ask every coordinator reachable at ``connect`` for its status message."""
    session = transport.open_session(
        transport.session_config("client", connect), f"no coordinator reachable at {connect}"
    )
    answers = []
    try:
        for reply in session.get("bfc/*/status", timeout=timeout):
            if reply.ok is None:
                continue
            try:
                answers.append(protocol.unpack(reply.ok.payload.to_bytes(), None))
            except ProtocolError:
                continue
    finally:
        session.close()
    return answers
