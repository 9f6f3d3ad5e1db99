"""Zenoh session set-up shared by the coordinator, its status query and the workers (DESIGN 2).

The one module of common/ that imports zenoh: the rover domain, the random streams and the
protocol never do, so a pure-core test needs no Zenoh.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import zenoh

from bfc.common.endpoints import validate_endpoint
from bfc.common.errors import ConfigurationError


def session_config(mode: str, endpoint: str, config_file: Path | None = None) -> zenoh.Config:
    """A ``peer`` listening on, or a ``client`` connecting to, ``endpoint`` (after the
    optional file's settings), with multicast scouting off."""
    if mode not in ("peer", "client"):
        raise ValueError(f"mode must be peer or client, not {mode!r}")
    config = zenoh.Config.from_file(str(config_file)) if config_file else zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    key = "listen/endpoints" if mode == "peer" else "connect/endpoints"
    config.insert_json5(key, json.dumps([validate_endpoint(endpoint)]))
    config.insert_json5("scouting/multicast/enabled", "false")
    return config


def open_session(config: zenoh.Config, failure: str) -> zenoh.Session:
    """``zenoh.open(config)``; ConfigurationError starting with ``failure`` if it fails."""
    try:
        return zenoh.open(config)
    except zenoh.ZError as error:
        problem = ConfigurationError(f"{failure}: {plain_error(str(error))}")
        problem.detail = str(error)  # zenoh's full text, with its source locations (--verbose)
        raise problem from None


def plain_error(text: str) -> str:
    """Zenoh's error text without the Rust source locations of its build (``at /root/.cargo/
    .../orchestrator.rs:447.``), which say nothing to a user."""
    cleaned = re.sub(r"\s+at\s+\S+\.rs:\d+\.?", "", text)
    return re.sub(r"\s+", " ", cleaned).strip().rstrip("!.") or text
