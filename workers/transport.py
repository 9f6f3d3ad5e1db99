"""Zenoh session set-up for workers (DESIGN 2)."""

from __future__ import annotations

import json
from pathlib import Path

import zenoh

from bfc.common.endpoints import validate_endpoint
from bfc.common.errors import ConfigurationError


def worker_config(connect: str, config_file: Path | None = None) -> zenoh.Config:
    """A client connecting to ``connect`` (after the optional file's settings), multicast off."""
    config = zenoh.Config.from_file(str(config_file)) if config_file else zenoh.Config()
    config.insert_json5("mode", json.dumps("client"))
    config.insert_json5("connect/endpoints", json.dumps([validate_endpoint(connect)]))
    config.insert_json5("scouting/multicast/enabled", "false")
    return config


def open_session(config: zenoh.Config, connect: str) -> zenoh.Session:
    try:
        return zenoh.open(config)
    except zenoh.ZError as error:
        raise ConfigurationError(f"cannot connect to {connect}: {error}") from None
