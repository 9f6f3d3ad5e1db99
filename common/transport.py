"""Zenoh session set-up shared by the coordinator, its status query and the workers (DESIGN 2).

The one module of common/ that imports zenoh: the rover domain, the random streams and the
protocol never do, so a pure-core test needs no Zenoh.
"""

from __future__ import annotations

import json
import os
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


#: config keys whose values are files that zenoh reads when a session opens
NAMED_FILES = (
    "transport/link/tls/root_ca_certificate",
    "transport/link/tls/listen_certificate",
    "transport/link/tls/listen_private_key",
    "transport/link/tls/connect_certificate",
    "transport/link/tls/connect_private_key",
    "transport/auth/usrpwd/dictionary_file",
    "transport/auth/pubkey/public_key_file",
    "transport/auth/pubkey/private_key_file",
    "transport/auth/pubkey/known_keys_file",
)


def check_named_files(config: zenoh.Config, config_file: Path | None) -> None:
    """ConfigurationError naming the first certificate, key or credentials file of ``config``
    that cannot be read: zenoh says only 'Unable to connect' when a client's is missing."""
    for key in NAMED_FILES:
        try:
            value = json.loads(config.get_json(key))
        except (zenoh.ZError, ValueError):
            continue
        if not isinstance(value, str) or not value:
            continue
        path = Path(value)
        if path.is_file() and os.access(path, os.R_OK):
            continue
        where = f" in {config_file}" if config_file else ""
        start = "" if path.is_absolute() else f" (relative to the working directory {Path.cwd()})"
        raise ConfigurationError(f"cannot read {value}{start}, named by {key}{where}")
