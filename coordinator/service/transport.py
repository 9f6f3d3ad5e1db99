"""Zenoh session set-up for the coordinator (DESIGN 2)."""

from __future__ import annotations

import time
from pathlib import Path

import zenoh

from bfc.common import protocol, transport
from bfc.common.errors import ConfigurationError, ProtocolError


def coordinator_config(listen: str, config_file: Path | None = None) -> zenoh.Config:
    """A peer listening on ``listen`` (after the optional file's settings), multicast off;
    ConfigurationError if a certificate or credentials file the file names is missing."""
    config = transport.session_config("peer", listen, config_file)
    transport.check_named_files(config, config_file)
    return config


def open_session(config: zenoh.Config, listen: str) -> zenoh.Session:
    zenoh.try_init_log_from_env()  # RUST_LOG=zenoh=warn logs the workers that TLS refused
    try:
        return transport.open_session(config, f"cannot listen on {listen}")
    except ConfigurationError as error:
        if "already in use" not in getattr(error, "detail", ""):
            raise  # e.g. a TLS listener without its certificate, or a protocol not allowed
        clash = ConfigurationError(f"{error} (is another coordinator using that port? "
                                   "choose another with --listen)")
        clash.detail = error.detail
        raise clash from None


def query_status(connect: str, timeout: float, config_file: Path | None = None) -> list[dict]:
    """Ask every coordinator reachable at ``connect`` for its status message (with the
    optional Zenoh config file's settings: TLS certificates, credentials)."""
    config = transport.session_config("client", connect, config_file)
    transport.check_named_files(config, config_file)
    session = transport.open_session(config, f"no coordinator reachable at {connect}")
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


def member_session(connect: str, config_file: Path | None = None) -> zenoh.Session:
    """A joined coordinator's session: a client of the first coordinator at ``connect``."""
    return transport.open_session(
        transport.session_config("client", connect, config_file), f"cannot connect to {connect}"
    )


def find_experiment(session: zenoh.Session, connect: str, timeout: float = 10.0) -> str:
    """The one experiment served at ``connect`` (from the coordinators' liveliness tokens);
    ConfigurationError if there is none or several (then --experiment chooses)."""
    found: set[str] = set()
    deadline = time.monotonic() + timeout
    while not found and time.monotonic() < deadline:
        for reply in session.liveliness().get("bfc/*/coordinator", timeout=1.0):
            if reply.ok is not None:
                try:
                    found.add(protocol.experiment_from_coordinator_key(str(reply.ok.key_expr)))
                except ProtocolError:
                    continue
        if not found:
            time.sleep(0.2)
    if not found:
        raise ConfigurationError(f"no coordinator serves an experiment at {connect}")
    if len(found) > 1:
        raise ConfigurationError(
            f"several experiments at {connect} ({', '.join(sorted(found))}); choose one "
            "with --experiment")
    return found.pop()
