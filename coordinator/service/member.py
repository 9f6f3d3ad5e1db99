"""A joined coordinator's side of scale-out: runs leased from the first coordinator, and a
store that streams what they produce back to it (DESIGN 7).

A joined process runs the same service loop as the first one (loop.py), with these two in
place of the database: :class:`MemberSource` leases runs over Zenoh and restores each from the
checkpoint that comes with it; :class:`RemoteStore` buffers rows, evaluations, checkpoints,
statuses and events, and each flush sends them as one ``run_report``. The first coordinator
writes them, or refuses the runs whose lease this process no longer holds (it was thought
lost, and the run was leased again); the loop then drops those runs.

A process joins by asking the first coordinator for a name (:func:`join`): it gets its
member id and a secret, which every lease request and report carries (DESIGN 7.1). A leased
run that cannot be restored is handed back at once, with one error line. A report answered
``quarantined`` stops the process: the first coordinator found its work wrong.

While the first coordinator cannot be reached, nothing is lost: rows stay buffered and every
flush tries again; leases are asked for again with a growing pause.
"""

from __future__ import annotations

import logging
import os
import socket
import time

import zenoh

from bfc.common import protocol
from bfc.common import run_protocol as rp
from bfc.common.errors import BfcError, ConfigurationError, ProtocolError
from bfc.coordinator.run import Run
from bfc.coordinator.service.rejections import UNKNOWN, Rejections, kind_of
from bfc.coordinator.service.remote_sink import NotNamedError
from bfc.coordinator.service.transport import replies_from
from bfc.coordinator.store.resume import restore_run

log = logging.getLogger("bfc.coordinator")

REPLY_TIMEOUT = 10.0  #: seconds a lease or report query waits for the first coordinator
#: the longest pause between two lease requests (with nothing to lease, the pause doubles)
LEASE_PAUSE_MAX = 5.0

#: Bad replies and refusals, logged per interval rather than one line each (rejections.py).
#: Only logged: a joined process's events reach the database in the reports that may be what
#: fails.
_refusals = Rejections()


#: what the first coordinator says of a member it did not name: it restarted (``resume``),
#: so this process joins it again (keeping its id when it can)
NOT_NAMED = "is not a member this coordinator named"


def _ask(session: zenoh.Session, key: str, payload: bytes, experiment: str,
         first: str | None = None) -> dict | None:
    """The first coordinator's reply to one query, or None if none came (or it was bad).
    With ``first`` (its Zenoh id, transport.first_coordinator_id), only that session's reply
    counts; other sessions' replies are counted and logged, never believed."""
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
            _refusals.record("another session's reply", UNKNOWN, where,
                             f"{others} reply(ies) not from the first coordinator, ignored")
        for reply in replies:
            if reply.ok is None:
                # the first coordinator's refusal, or Zenoh's own error (a timeout)
                text = reply.err.payload.to_bytes()[:300] if reply.err else b""
                said = text.decode(errors="replace")
                _refusals.record("error reply", UNKNOWN, where, said)
                if NOT_NAMED in said:
                    raise NotNamedError(said)
                return None
            return protocol.unpack(reply.ok.payload.to_bytes(), experiment)
    except ProtocolError as error:
        _refusals.record(kind_of(error), UNKNOWN, where, f"a bad reply: {error}")
    except zenoh.ZError as error:
        log.warning("no usable answer from the first coordinator: %s", error)
    return None


def label() -> str:
    """This process's readable part of its member id: host and pid."""
    host = "".join(c if c.isascii() and (c.isalnum() or c in "-_.") else "-"
                   for c in socket.gethostname())[:40] or "host"
    return f"{host}-{os.getpid()}"


def join(session: zenoh.Session, experiment: str, first: str | None = None,
         timeout: float = 3600.0, on_wait=None, name: str | None = None) -> tuple[str, str]:
    """(member id, secret) from the first coordinator, asking until it answers; ``name``:
    the id to ask for (default: :func:`label`)."""
    pause, until, said = 0.2, time.monotonic() + timeout, False
    request = rp.encode_join(experiment, name or label())
    while True:
        try:
            body = _ask(session, rp.key_run_join(experiment), request, experiment, first)
        except NotNamedError:
            body = None
        if body is not None:
            try:
                return rp.decode_joined(body)
            except ProtocolError as error:
                _refusals.record(kind_of(error), UNKNOWN, "run join", f"a bad reply: {error}")
        if time.monotonic() > until:
            raise ConfigurationError(f"the coordinator of experiment {experiment} did not "
                                     f"let this process join for {timeout:.0f} s")
        if not said and on_wait is not None:
            on_wait()
        said = True
        time.sleep(pause)
        pause = min(5.0, pause * 1.5)


class MemberSource:
    """Runs leased from the first coordinator, at most what the caller asks for."""

    def __init__(self, session: zenoh.Session, experiment: str, member_id: str,
                 on_variant=None, secret: str = "0" * rp.SECRET_LENGTH,
                 first: str | None = None) -> None:
        self.session = session
        self.first = first  #: the first coordinator's Zenoh id: only its replies count
        self.experiment = experiment
        self.member_id = member_id
        self.secret = secret
        self.tokens: dict[int, str] = {}  #: run id -> the lease it is held under
        #: runs leased that could not be restored: handed back by the next report
        self.unusable: dict[int, str] = {}
        self._finished = False
        self._next_ask = 0.0
        self._pause = 0.25
        self._on_variant = on_variant  # called with each new variant (kernel warm-up)
        self._variants: set[str] = set()

    def take(self, count: int) -> list[Run]:
        now = time.monotonic()
        if count <= 0 or self._finished or now < self._next_ask:
            return []
        try:
            body = _ask(self.session, rp.key_run_lease(self.experiment),
                        rp.encode_lease_request(self.experiment, self.member_id, self.secret,
                                                count), self.experiment, self.first)
        except NotNamedError:
            self.join_again()
            body = None
        runs = []
        try:
            leased, finished = ([], False) if body is None else rp.decode_lease(body)
        except ProtocolError as error:
            _refusals.record(kind_of(error), UNKNOWN, "run lease", f"a bad reply: {error}")
            leased, finished = [], False
        for item in leased:
            try:
                run = restore_run(item.run_id, item.config, item.state)
            except BfcError as error:
                log.error("a leased run cannot be restored (%s); it is handed back", error)
                self.unusable[item.run_id] = item.lease
                continue
            if self._on_variant is not None and run.config.variant not in self._variants:
                self._variants.add(run.config.variant)
                self._on_variant(run.config.variant)
            self.tokens[item.run_id] = item.lease
            runs.append(run)
        self._finished = finished
        # Nothing to do, or no answer: ask again later, more slowly each time (up to 5 s).
        self._pause = 0.25 if runs else min(LEASE_PAUSE_MAX, self._pause * 2)
        self._next_ask = time.monotonic() + (0.0 if runs else self._pause)
        return runs

    def join_again(self) -> None:
        """The first coordinator does not know this process (it restarted): join it again,
        under the same id if it is free. The runs held are refused by its reports then."""
        member_id, self.secret = join(self.session, self.experiment, self.first,
                                      name=self.member_id)
        log.warning("joined the first coordinator again (it restarted)%s",
                    "" if member_id == self.member_id else f", now as {member_id}")
        if member_id != self.member_id:
            self.member_id = member_id  # its token keeps the old id: it is thought alive
            # only while it reports (owner.py's lease expiry)

    def finished(self) -> bool:
        return self._finished

    def done_with(self, run: Run) -> None:
        """The run's last report (completed or failed) is queued in the store."""

    def note(self, run_id: int, generations_done: int) -> None:
        """Progress is the first coordinator's to track (it reads the run reports)."""

    def reopen(self, run_id: int) -> None:
        """A run finished here goes back to the first coordinator's queue, from the start
        (RemoteStore.rewind reports it)."""
