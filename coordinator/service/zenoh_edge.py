"""The coordinator's Zenoh edge: its session, queryables, liveliness and replies
(docs/design.md §2).

The service loop (loop.py) and what it drives (dispatch.py, run_lending.py, status.py) never
see a Zenoh object. This module declares the coordinator's keys and turns what arrives into
the plain events of events.py:

- each query becomes an :class:`~bfc.coordinator.service.events.Asked`: the role of its key,
  its payload (its size now, its bytes read on the loop's thread, once) and a
  :class:`ZenohReply`, the handle that answers it;
- each liveliness sample becomes a join or leave (``WorkerTokenChanged``,
  ``MemberTokenChanged``: the id at the end of the key, and whether the token is present).

The callbacks run on Zenoh's threads and only hand the event to ``intake`` (the loop's
bounded queue, event_queue.py, which may refuse it with ``busy``).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path

import zenoh

from bfc.common import protocol, zenoh_sessions
from bfc.common import run_protocol as rp
from bfc.common.errors import ConfigurationError
from bfc.coordinator.service import events
from bfc.coordinator.service.events import Asked, MemberTokenChanged, WorkerTokenChanged

log = logging.getLogger("bfc.coordinator")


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


class ZenohReply:
    """The reply handle of one Zenoh query (events.ReplyHandle): answers on ``key`` and ends
    the query; an asker that is gone makes no error."""

    __slots__ = ("_query", "_key", "_experiment")

    def __init__(self, query: zenoh.Query, key: str, experiment: str) -> None:
        self._query = query
        self._key = key
        self._experiment = experiment

    def reply(self, payload: bytes) -> None:
        try:
            self._query.reply(self._key, payload)
        except zenoh.ZError:
            pass  # the querier is gone
        self._query.drop()

    def refuse(self, reason: str) -> None:
        try:
            self._query.reply_err(protocol.pack(self._experiment, "error", reason=reason))
        except zenoh.ZError:
            pass
        self._query.drop()

    def drop(self) -> None:
        self._query.drop()


def asked(query: zenoh.Query, kind: str, key: str, experiment: str) -> Asked:
    """A Zenoh query as the loop takes it: its size now, its bytes when the loop reads them
    (events.Asked says why)."""
    payload = query.payload
    return Asked(kind, None, ZenohReply(query, key, experiment),
                 0 if payload is None else len(payload),
                 None if payload is None else payload.to_bytes)


def token_id(sample: zenoh.Sample) -> tuple[str, bool]:
    """(the id at the end of a liveliness token's key, whether the token is present)."""
    return str(sample.key_expr).rsplit("/", 1)[-1], sample.kind == zenoh.SampleKind.PUT


class CoordinatorEdge:
    """The keys one coordinator process serves, declared on ``session``; what arrives goes
    to ``intake`` as plain events (``intake(event, kind)`` for a query, which may refuse it;
    ``intake(event, None)`` for a liveliness change, which it always takes)."""

    def __init__(self, session: zenoh.Session, experiment: str,
                 intake: Callable[[object, str | None], object]) -> None:
        self.session = session
        self.experiment = experiment
        self._intake = intake
        self._declared: list = []
        self._token = None

    def _queryable(self, key: str, kind: str) -> None:
        experiment, intake = self.experiment, self._intake
        self._declared.append(self.session.declare_queryable(
            key, lambda query: intake(asked(query, kind, key, experiment), kind)))

    def _tokens(self, key: str, event: Callable[[str, bool], object]) -> None:
        intake = self._intake
        self._declared.append(self.session.liveliness().declare_subscriber(
            key, lambda sample: intake(event(*token_id(sample)), None), history=True))

    def open_first(self, lending: bool) -> None:
        """The first coordinator's keys: work, results, status and the worker tokens; with
        ``lending``, the joined processes' join, lease and run rows keys and their tokens."""
        exp = self.experiment
        self._queryable(protocol.key_work(exp), events.WORK)
        self._queryable(protocol.key_result(exp), events.RESULT)
        self._queryable(protocol.key_status(exp), events.STATUS)
        self._tokens(protocol.key_workers(exp), WorkerTokenChanged)
        if lending:
            self._queryable(rp.key_run_join(exp), events.RUN_JOIN)
            self._queryable(rp.key_run_lease(exp), events.RUN_LEASE)
            self._queryable(rp.key_run_rows(exp), events.RUN_ROWS)
            self._tokens(rp.key_members(exp), MemberTokenChanged)
        self._token = self.session.liveliness().declare_token(protocol.key_coordinator(exp))

    def open_joined(self, member_id: str) -> None:
        """A joined process's keys: it serves bfc-worker processes too, on keys of its own."""
        exp = self.experiment
        self._queryable(protocol.key_work(exp, member_id), events.WORK)
        self._queryable(protocol.key_result(exp, member_id), events.RESULT)
        self._tokens(protocol.key_workers(exp), WorkerTokenChanged)
        self._token = self.session.liveliness().declare_token(rp.key_member(exp, member_id))

    def close(self) -> None:
        if self._token is not None:
            self._token.undeclare()
            self._token = None
        for entity in self._declared:
            entity.undeclare()
        self._declared = []
