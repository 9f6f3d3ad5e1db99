"""Zenoh session set-up for workers (DESIGN 2): a client of the coordinator."""

from __future__ import annotations

from pathlib import Path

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
