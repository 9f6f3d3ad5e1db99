"""Zenoh session set-up for the coordinator (DESIGN 2)."""

from __future__ import annotations

import json
from pathlib import Path

import zenoh

from bfc.common import protocol
from bfc.common.endpoints import validate_endpoint
from bfc.common.errors import ConfigurationError, ProtocolError


def coordinator_config(listen: str, config_file: Path | None = None) -> zenoh.Config:
    """A peer listening on ``listen`` (after the optional file's settings), multicast off."""
    config = zenoh.Config.from_file(str(config_file)) if config_file else zenoh.Config()
    config.insert_json5("mode", json.dumps("peer"))
    config.insert_json5("listen/endpoints", json.dumps([validate_endpoint(listen)]))
    config.insert_json5("scouting/multicast/enabled", "false")
    return config


def open_session(config: zenoh.Config, listen: str) -> zenoh.Session:
    try:
        return zenoh.open(config)
    except zenoh.ZError as error:
        raise ConfigurationError(
            f"cannot listen on {listen}: {error} (is another coordinator using that port? "
            "choose another with --listen)"
        ) from None


def query_status(connect: str, timeout: float) -> list[dict]:
    """Ask every coordinator reachable at ``connect`` for its status message."""
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps("client"))
    config.insert_json5("connect/endpoints", json.dumps([validate_endpoint(connect)]))
    config.insert_json5("scouting/multicast/enabled", "false")
    try:
        session = zenoh.open(config)
    except zenoh.ZError:
        raise ConfigurationError(f"no coordinator reachable at {connect}") from None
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
