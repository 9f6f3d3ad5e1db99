"""Zenoh session set-up for workers (DESIGN 2): a client of the coordinator."""

from __future__ import annotations

from pathlib import Path

import zenoh

from bfc.common import transport


def worker_config(connect: str, config_file: Path | None = None) -> zenoh.Config:
    """A client connecting to ``connect`` (after the optional file's settings), multicast off."""
    return transport.session_config("client", connect, config_file)


def open_session(config: zenoh.Config, connect: str) -> zenoh.Session:
    return transport.open_session(config, f"cannot connect to {connect}")
