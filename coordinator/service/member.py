"""A joined coordinator's side of scale-out: runs leased from the first coordinator, and a
store that streams what they produce back to it (docs/design.md §6.2).

A joined process runs the same service loop as the first one (loop.py), with these two in
place of the database: :class:`MemberSource` leases runs over Zenoh and restores each from the
checkpoint that comes with it; :class:`RemoteStore` (remote_sink.py) buffers rows, evaluations,
checkpoints, statuses and events, and each flush sends them as one message of run rows. The
first coordinator writes them, or refuses the runs whose lease this process no longer holds
(it was thought lost, and the run was leased again); the loop then drops those runs.

A process joins by asking the first coordinator for a name (:func:`join`): it gets its
member id and a secret, which every lease request and report carries (docs/design.md §7.2). A leased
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

from bfc.common import run_protocol as rp
from bfc.common.errors import BfcError, ConfigurationError, NotNamedError, ProtocolError
from bfc.coordinator.run import Run
from bfc.coordinator.run_checkpoints import restore_run
from bfc.coordinator.service.event_queue import UNKNOWN, kind_of
from bfc.coordinator.service.member_zenoh_edge import FirstCoordinatorLink
from bfc.coordinator.service.member_zenoh_edge import refusals as _refusals

log = logging.getLogger("bfc.coordinator")

#: the longest pause between two lease requests (with nothing to lease, the pause doubles)
LEASE_PAUSE_MAX = 5.0


def label() -> str:
    """This process's readable part of its member id: host and pid."""
    host = "".join(c if c.isascii() and (c.isalnum() or c in "-_.") else "-"
                   for c in socket.gethostname())[:40] or "host"
    return f"{host}-{os.getpid()}"


def join(session, experiment: str, first: str | None = None, timeout: float = 3600.0,
         on_wait=None, name: str | None = None) -> tuple[str, str]:
    """(member id, secret) from the first coordinator, asking until it answers; ``session``:
    the client session (member_zenoh_edge.member_session); ``name``: the id to ask for
    (default: :func:`label`)."""
    pause, until, said = 0.2, time.monotonic() + timeout, False
    request = rp.encode_join(experiment, name or label())
    ask = FirstCoordinatorLink(session, experiment, first).asker(rp.key_run_join(experiment))
    while True:
        try:
            body = ask(request)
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

    def __init__(self, session, experiment: str, member_id: str,
                 on_variant=None, secret: str = "0" * rp.SECRET_LENGTH,
                 first: str | None = None) -> None:
        """``session``: the client session (member_zenoh_edge.member_session)."""
        self.session = session
        self._ask_lease = FirstCoordinatorLink(session, experiment, first).asker(
            rp.key_run_lease(experiment))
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
            body = self._ask_lease(rp.encode_lease_request(
                self.experiment, self.member_id, self.secret, count))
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
            # only while it reports (run_lending.py's lease expiry)

    def finished(self) -> bool:
        return self._finished

    def done_with(self, run: Run) -> None:
        """The run's last report (completed or failed) is queued in the store."""

    def note(self, run_id: int, generations_done: int) -> None:
        """Progress is the first coordinator's to track (it reads the run reports)."""

    def reopen(self, run_id: int) -> None:
        """A run finished here goes back to the first coordinator's queue, from the start
        (RemoteStore.rewind reports it)."""
