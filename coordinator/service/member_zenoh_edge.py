"""Zenoh session set-up for the coordinator, and answers taken from the first coordinator
alone (DESIGN 2).

Any peer that reaches the first coordinator's port can declare a queryable on its keys or a
coordinator liveliness token of its own. A client session connected to the first coordinator
(``status``, a joined process) knows that coordinator's Zenoh id (:func:`first_coordinator_id`:
a client's one peer), and every reply says which session sent it (``replier_id``), so
:func:`answers_from` keeps the replies of that session and only counts the others. Liveliness
replies say nothing of their source, so discovery asks the first coordinator's status instead
(:func:`find_experiment`).

A query reaches every matching queryable either way; these ask with target ALL and without
consolidation, as Zenoh's default (latest-per-key consolidation) keeps one reply per key, and
another session's reply on the same key can replace the first coordinator's (measured,
zenoh-python 1.10.2).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterable
from pathlib import Path

import zenoh

from bfc.common import protocol, zenoh_sessions
from bfc.common.errors import ConfigurationError, ProtocolError

log = logging.getLogger(__name__)

#: seconds a new client session waits for its link to the first coordinator to show
CONNECTION_WAIT = 2.0
#: every experiment's status key: what discovery and ``status`` ask
STATUS_KEYS = protocol.key_status("*")


def coordinator_config(listen: str, config_file: Path | None = None) -> zenoh.Config:
    """A peer listening on ``listen`` (after the optional file's settings), multicast off;
    ConfigurationError if a certificate or credentials file the file names is missing."""
    config = zenoh_sessions.session_config("peer", listen, config_file)
    zenoh_sessions.check_named_files(config, config_file)
    return config


def open_session(config: zenoh.Config, listen: str) -> zenoh.Session:
    zenoh.try_init_log_from_env()  # RUST_LOG=zenoh=warn logs the workers that TLS refused
    try:
        return zenoh_sessions.open_session(config, f"cannot listen on {listen}")
    except ConfigurationError as error:
        if "already in use" not in getattr(error, "detail", ""):
            raise  # e.g. a TLS listener without its certificate, or a protocol not allowed
        clash = ConfigurationError(f"{error} (is another coordinator using that port? "
                                   "choose another with --listen)")
        clash.detail = error.detail
        raise clash from None


def member_session(connect: str, config_file: Path | None = None) -> zenoh.Session:
    """A joined coordinator's session: a client of the first coordinator at ``connect``."""
    return zenoh_sessions.open_session(
        zenoh_sessions.session_config("client", connect, config_file), f"cannot connect to {connect}"
    )


def query_status(connect: str, timeout: float, config_file: Path | None = None
                 ) -> tuple[list[dict], int]:
    """The status message(s) of the first coordinator at ``connect`` (with the optional Zenoh
    config file's settings: TLS certificates, credentials), and how many answers other
    sessions gave, which are ignored."""
    config = zenoh_sessions.session_config("client", connect, config_file)
    zenoh_sessions.check_named_files(config, config_file)
    session = zenoh_sessions.open_session(config, f"no coordinator reachable at {connect}")
    try:
        first = first_coordinator_id(session, connect)
        samples, ignored = answers_from(session, first, STATUS_KEYS, timeout=timeout)
    finally:
        session.close()
    answers = []
    for sample in samples:
        try:
            answers.append(protocol.unpack(sample.payload.to_bytes(), None))
        except ProtocolError:
            continue
    return answers, ignored


def first_coordinator_id(session: zenoh.Session, connect: str,
                         wait: float = CONNECTION_WAIT) -> str:
    """The Zenoh id, as a string, of the first coordinator that the client ``session``
    connected to at ``connect`` (a client's one peer), once the link shows (within ``wait``
    seconds); ConfigurationError if none does, or if ``connect`` is a Zenoh router."""
    until = time.monotonic() + wait
    while True:
        peers = [str(zid) for zid in session.info.peers_zid()]
        if len(peers) == 1:
            return peers[0]
        if time.monotonic() >= until:
            break
        time.sleep(0.02)
    if peers:
        raise ConfigurationError(f"{len(peers)} Zenoh peers answer at {connect}, not one "
                                 "coordinator; connect to the first coordinator's endpoint")
    if session.info.routers_zid():
        raise ConfigurationError(f"{connect} is a Zenoh router, not a coordinator; connect to "
                                 "the first coordinator's endpoint")
    raise ConfigurationError(f"no coordinator at {connect}: the connection to it did not show "
                             f"within {wait:g} s")


def replier_of(reply: zenoh.Reply) -> str | None:
    """The Zenoh id, as a string, of the session that sent ``reply`` (None if it says
    nothing)."""
    zid = getattr(getattr(reply, "replier_id", None), "zid", None)
    return None if zid is None else str(zid)


def sort_replies(replies: Iterable[zenoh.Reply], first: str, stop_at_first: bool = False
                 ) -> tuple[list[zenoh.Reply], int]:
    """(the replies of the session ``first``, how many came from any other or did not say
    whose they are). ``stop_at_first``: stop reading at the first one of ``first``."""
    first = str(first)
    mine: list[zenoh.Reply] = []
    others = 0
    for reply in replies:
        if replier_of(reply) != first:
            others += 1
            continue
        mine.append(reply)
        if stop_at_first:
            break
    return mine, others


def replies_from(session: zenoh.Session, first: str, selector: str, *,
                 payload: bytes | None = None, timeout: float, stop_at_first: bool = False
                 ) -> tuple[list[zenoh.Reply], int]:
    """``session.get(selector, payload=payload)`` to every matching queryable, unconsolidated:
    (the replies, ok or error, of the session ``first`` (:func:`first_coordinator_id`), how
    many replies came from other sessions). It returns when every queryable has answered or
    after ``timeout`` seconds, or with ``stop_at_first`` at the first reply of ``first`` (so a
    queryable of another session that never answers costs nothing). An error reply
    ``Timeout`` may carry the id of ``first`` when another session's queryable did not answer:
    the first coordinator's Zenoh routing sends it."""
    replies = session.get(selector, payload=payload, timeout=timeout,
                          target=zenoh.QueryTarget.ALL,
                          consolidation=zenoh.ConsolidationMode.NONE)
    return sort_replies(replies, first, stop_at_first)


def answers_from(session: zenoh.Session, first: str, selector: str, *,
                 payload: bytes | None = None, timeout: float, stop_at_first: bool = False
                 ) -> tuple[list[zenoh.Sample], int]:
    """:func:`replies_from`'s ok replies of ``first`` (their samples), and how many replies
    came from other sessions."""
    replies, others = replies_from(session, first, selector, payload=payload, timeout=timeout,
                                   stop_at_first=stop_at_first)
    return [reply.ok for reply in replies if reply.ok is not None], others


def status_experiment(key: str, payload: bytes) -> str | None:
    """The experiment a status answer is of, if its key (``bfc/<exp>/status``) and its body
    name the same one; None if it is not a status answer."""
    parts = key.split("/")
    if len(parts) != 3 or parts[0] != "bfc" or parts[2] != "status" or not parts[1]:
        return None
    try:
        body = protocol.unpack(payload, parts[1])
    except ProtocolError:
        return None
    return parts[1] if body.get("type") == "status" else None


def find_experiment(session: zenoh.Session, connect: str, timeout: float = 10.0) -> str:
    """The one experiment served at ``connect``: the one the first coordinator's own status
    answer names (not the coordinator liveliness tokens: any peer can declare one, and a
    liveliness reply does not say whose it is). ConfigurationError if the first coordinator
    names none within ``timeout`` seconds, or several (then --experiment chooses)."""
    first = first_coordinator_id(session, connect)
    found: set[str] = set()
    ignored = 0
    deadline = time.monotonic() + timeout
    while not found and (remaining := deadline - time.monotonic()) > 0:
        samples, others = answers_from(session, first, STATUS_KEYS,
                                       timeout=min(2.0, max(remaining, 0.1)))
        ignored += others
        found = {experiment for sample in samples
                 if (experiment := status_experiment(str(sample.key_expr),
                                                     sample.payload.to_bytes()))}
        if not found:
            time.sleep(min(0.2, max(deadline - time.monotonic(), 0.0)))
    if ignored:
        log.warning("ignored %d status answer(s) from other sessions, not the coordinator "
                    "at %s", ignored, connect)
    if not found:
        raise ConfigurationError(f"no coordinator serves an experiment at {connect}")
    if len(found) > 1:
        raise ConfigurationError(
            f"several experiments at {connect} ({', '.join(sorted(found))}); choose one "
            "with --experiment")
    return found.pop()
