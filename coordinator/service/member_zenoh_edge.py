"""The Zenoh edge of a client of the first coordinator (a joined process, ``status``, the
discovery of an experiment): its session, and answers taken from the first coordinator alone
(docs/design.md §2.1 and §7.6).

A joined process asks through a :class:`FirstCoordinatorLink`: ``link.asker(key)`` is a plain
``ask(payload) -> dict | None`` callable (the reply's envelope, or None when no good reply
came), so what asks (member.py) needs no Zenoh.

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
from collections.abc import Callable, Iterable
from pathlib import Path

import zenoh

from bfc.common import protocol, zenoh_sessions
from bfc.common.errors import ConfigurationError, NotNamedError, ProtocolError
from bfc.coordinator.service.event_queue import UNKNOWN, Rejections, kind_of

log = logging.getLogger(__name__)

REPLY_TIMEOUT = 10.0  #: seconds a lease or run rows query waits for the first coordinator

#: Bad replies and refusals, logged per interval rather than one line each (event_queue.py).
#: Only logged: a joined process's events reach the database in the run rows that may be what
#: fails.
refusals = Rejections()

#: what the first coordinator says of a member it did not name: it restarted (``resume``),
#: so this process joins it again (keeping its id when it can)
NOT_NAMED = "is not a member this coordinator named"



#: seconds a new client session waits for its link to the first coordinator to show
CONNECTION_WAIT = 2.0
#: every experiment's status key: what discovery and ``status`` ask
STATUS_KEYS = protocol.key_status("*")


def member_session(connect: str, config_file: Path | None = None) -> zenoh.Session:
    """A joined coordinator's session: a client of the first coordinator at ``connect``."""
    return zenoh_sessions.open_session(
        zenoh_sessions.session_config("client", connect, config_file),
        f"cannot connect to {connect}"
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


def ask_first(session: zenoh.Session, key: str, payload: bytes, experiment: str,
              first: str | None = None) -> dict | None:
    """The first coordinator's reply to one query, or None if none came (or it was bad);
    NotNamedError if it does not know the asker. With ``first`` (its Zenoh id,
    :func:`first_coordinator_id`), only that session's reply counts; other sessions' replies
    are counted and logged, never believed."""
    where = "run " + key.rsplit("/", 1)[-1]  # run lease, run report
    try:
        if first is not None:
            # A client session's one peer is the session at the endpoint it connects to: the
            # first coordinator, which may have restarted (a new id) since the join.
            peers = [str(zid) for zid in session.info.peers_zid()]
            first = peers[0] if len(peers) == 1 else first
        if first is None:
            replies, others = list(session.get(key, payload=payload, timeout=REPLY_TIMEOUT)), 0
        else:
            replies, others = replies_from(session, first, key, payload=payload,
                                           timeout=REPLY_TIMEOUT, stop_at_first=True)
        if others:
            refusals.record("another session's reply", UNKNOWN, where,
                            f"{others} reply(ies) not from the first coordinator, ignored")
        for reply in replies:
            if reply.ok is None:
                # the first coordinator's refusal, or Zenoh's own error (a timeout)
                text = reply.err.payload.to_bytes()[:300] if reply.err else b""
                said = text.decode(errors="replace")
                refusals.record("error reply", UNKNOWN, where, said)
                if NOT_NAMED in said:
                    raise NotNamedError(said)
                return None
            return protocol.unpack(reply.ok.payload.to_bytes(), experiment)
    except ProtocolError as error:
        refusals.record(kind_of(error), UNKNOWN, where, f"a bad reply: {error}")
    except zenoh.ZError as error:
        log.warning("no usable answer from the first coordinator: %s", error)
    return None


class FirstCoordinatorLink:
    """A joined process's way to ask the first coordinator: plain callables over a client
    session (``first``: the first coordinator's Zenoh id, or None to believe any reply)."""

    def __init__(self, session: zenoh.Session, experiment: str, first: str | None) -> None:
        self.session = session
        self.experiment = experiment
        self.first = first

    def ask(self, key: str, payload: bytes) -> dict | None:
        """:func:`ask_first` on ``key``: the reply's envelope or None; NotNamedError."""
        return ask_first(self.session, key, payload, self.experiment, self.first)

    def asker(self, key: str) -> Callable[[bytes], dict | None]:
        """``ask(payload) -> dict | None`` on ``key`` (e.g. the run rows key, for the store
        that sends them)."""
        return lambda payload: self.ask(key, payload)
