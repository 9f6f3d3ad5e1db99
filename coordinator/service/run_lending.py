"""The lending side of the first coordinator: the queue of runs, and what joined processes send.

:class:`LendingSource` is the run source of the first coordinator's own loop: it takes runs
from the queue (:class:`~bfc.coordinator.service.run_leases.RunLeases`) as
:data:`~bfc.coordinator.service.run_leases.FIRST_COORDINATOR`, restoring each from its latest
checkpoint, so at most ``max_active_runs`` are in memory. A checkpoint that cannot be
restored does not stop it: the run starts again from generation 0, with an error line and an
event.

:class:`RunLending` answers the joined coordinators on the loop's thread: joins, run leases,
run rows and the members' liveliness (docs/design.md §6.1 and §7.2), each query a plain
message with a reply handle (events.Asked), decoded once (run_protocol.py). Only a member it
named, with that member's secret, may lease or send rows; rows are accepted only under a lease
the member holds, and only if they pass leased_run_rows.py's checks; a member that breaks a
rule, or whose work does not verify (span_checks.py), is quarantined and its work undone. It
alone writes the store.
"""

from __future__ import annotations

import logging
import time

from bfc.common import protocol
from bfc.common import run_protocol as rp
from bfc.common.errors import ProtocolError, RunStateError
from bfc.coordinator.run import Run
from bfc.coordinator.run_checkpoints import restore_run
from bfc.coordinator.service.event_queue import Rejections, kind_of, sender_of
from bfc.coordinator.service.events import Asked
from bfc.coordinator.service.leased_run_rows import LeasedRuns
from bfc.coordinator.service.member_trust import Member, Members
from bfc.coordinator.service.run_leases import FIRST_COORDINATOR, RunLeases
from bfc.coordinator.service.run_rows_checks import RunRowsRefused
from bfc.coordinator.service.span_checks import NOT_CHECKED, SpanPolicy, SpanVerifier
from bfc.coordinator.service.status import stored_arms
from bfc.coordinator.store.results_store import ResultsStore

#: a member's lease on a run without a new row for this long expires (seconds)
RUN_LEASE_SECONDS = 120.0
#: the most runs one member holds at once
MEMBER_MAX_RUNS = 64

log = logging.getLogger("bfc.coordinator")


class LendingSource:
    """Runs for the first coordinator's own loop, and the progress of every run."""

    def __init__(self, store: ResultsStore, run_ids: list[int]) -> None:
        self.store = store
        planned = store.planned_generations(run_ids)
        self.total: dict[int, int] = planned
        self.done: dict[int, int] = store.generations_done(run_ids)
        self.baseline = sum(self.done.values())  #: generations stored before this process
        self.labels: dict[int, tuple[str, int]] = store.run_labels(run_ids)
        self.arms: dict[int, str] = stored_arms(store, run_ids)  #: run id -> arm label
        unfinished = store.unfinished_ids(run_ids)
        self.leases = RunLeases(unfinished)

    #: a study's seed decider (coordinator/app/seed_decider.py): called with no argument,
    #: it returns the ids of the runs it adds to the experiment; None for a plain sweep
    grower = None

    def grow(self) -> bool:
        """Ask the study's decider, if any, for more runs (after a flush, so that it reads
        every finished run); queue those it adds. Whether it added any."""
        if self.grower is None:
            return False
        run_ids = self.grower()
        if not run_ids:
            return False
        self.total.update(self.store.planned_generations(run_ids))
        self.done.update(self.store.generations_done(run_ids))
        self.labels.update(self.store.run_labels(run_ids))
        self.arms = stored_arms(self.store, list(self.total))
        self.leases.add(self.store.unfinished_ids(run_ids))
        return True

    def take(self, count: int) -> list[Run]:
        runs = []
        for run_id, _ in self.leases.lease(FIRST_COORDINATOR, count):
            config_text, blob = self.store.run_config_and_checkpoint(run_id)
            try:
                runs.append(restore_run(run_id, config_text, blob))
            except RunStateError as error:
                if blob is None:
                    raise  # its config itself is unreadable: nothing to fall back on
                log.error("%s; run %d starts again from generation 0", error, run_id)
                self.store.add_event("checkpoint_refused", str(error)[:500], run_id=run_id)
                self.store.rewind(run_id, 0, None)
                self.note(run_id, 0)
                runs.append(restore_run(run_id, config_text, None))
        return runs

    def finished(self) -> bool:
        """Every run finished, and no span of a member waits for its check (its verdict may
        send runs back to the queue)."""
        return self.leases.all_finished() and (self.verifying is None or not self.verifying())

    #: whether member spans are still being checked (set by the RunLending)
    verifying = None

    def done_with(self, run: Run) -> None:
        self.leases.finish(run.run_id)

    def note(self, run_id: int, generations_done: int) -> None:
        self.done[run_id] = generations_done

    def reopen(self, run_id: int) -> None:
        """A run finished here is computed again from the start (verification.py)."""
        self.done[run_id] = 0
        self.leases.reopen(run_id)


class RunLending:
    """Answers joins, run leases and run reports; tracks the members' liveliness."""

    def __init__(self, experiment: str, source: LendingSource, store: ResultsStore,
                 policy: SpanPolicy | None = None, lease_seconds: float = RUN_LEASE_SECONDS,
                 member_max_runs: int = MEMBER_MAX_RUNS) -> None:
        self.experiment = experiment
        self.source = source
        self.leases = source.leases
        self.store = store
        self.members = Members()
        self.policy = policy or SpanPolicy()
        self.verifier = SpanVerifier()
        self.runs = LeasedRuns(self.leases, store, source, self.policy, self.verifier)
        source.verifying = lambda: not self.verifier.idle()
        self.lease_seconds = lease_seconds
        self.member_max_runs = member_max_runs
        #: where refused messages are counted; the Coordinator gives its own (event_queue.py)
        self.rejections = Rejections()

    @classmethod
    def with_settings(cls, experiment: str, source: LendingSource, store: ResultsStore,
                     options) -> RunLending:
        """An RunLending with the member-trust settings of ``options`` (ServiceSettings)."""
        policy = SpanPolicy(options.member_probation_spans, options.member_check_fraction,
                            options.member_check_seed)
        return cls(experiment, source, store, policy, options.run_lease_seconds,
                   options.member_max_runs)

    def member_changed(self, member_id: str, present: bool) -> None:
        """A member's liveliness token came (``present``) or went; a token of an id this
        process never gave (or of a member gone already) changes nothing."""
        if present:
            if self.members.token_appeared(member_id) is not None:
                log.info("coordinator process %s joined", member_id)
                self.store.add_event("member_joined", worker_id=member_id)
            return
        if self.members.token_gone(member_id) is None:
            return
        lost = self.leases.member_lost(member_id)
        for run_id in lost:
            self.runs.forget(run_id)
        log.warning("coordinator process %s left; its %d run(s) go back to the queue",
                    member_id, len(lost))
        self.store.add_event("member_lost", ",".join(map(str, lost)), worker_id=member_id)

    def answer_join(self, asked: Asked) -> None:
        try:
            member = self.members.join(rp.decode_join_query(asked.read(), self.experiment))
        except (ProtocolError, OverflowError) as error:
            self._reject(asked, error)
            return
        asked.handle.reply(rp.encode_joined(self.experiment, member.member_id, member.secret))

    def _member(self, member_id: str, secret: str) -> Member:
        """The member a request claims to be, if its secret is right; ProtocolError if not."""
        member = self.members.get(member_id, secret)
        if member is None:
            raise ProtocolError(f"{member_id[:64]!r} is not a member this coordinator named, "
                                "or its secret is wrong")
        return member

    def answer_lease(self, asked: Asked, finishing: bool = False) -> None:
        request = None
        try:
            request = rp.decode_lease_query(asked.read(), self.experiment)
            member = self._member(request.member_id, request.secret)
            if member.quarantined is not None:
                raise ProtocolError(f"quarantined: {member.quarantined}")
        except ProtocolError as error:
            self._reject(asked, error, request and request.member_id)
            return
        leased = []
        if self.members.present(member) and not finishing:
            for run_id, token in self.leases.lease(member.member_id, request.count,
                                                   self.member_max_runs):
                config_text, blob = self.store.run_config_and_checkpoint(run_id)
                self.runs.leased(member, run_id, token, config_text, blob)
                leased.append(rp.LeasedRun(run_id, token, config_text, blob))
                self.store.add_event("run_leased", f"run {run_id}", worker_id=member.member_id,
                                     run_id=run_id)
        finished = finishing or self.leases.all_finished()
        asked.handle.reply(rp.encode_lease(self.experiment, leased, finished))

    def receive_run_rows(self, asked: Asked) -> None:
        message = None
        try:
            message = rp.decode_run_rows_query(asked.read(), self.experiment)
            member = self._member(message.member_id, message.secret)
        except ProtocolError as error:
            self._reject(asked, error, message and message.member_id)
            return
        rate, reports, events = message.rate, message.runs, message.events
        refused = []
        for report in reports:
            if member.quarantined is not None:
                refused.append(report.run_id)
            elif self.leases.holds(member.member_id, report.run_id, report.lease):
                try:
                    self.runs.accept(member, report)
                except RunRowsRefused as error:
                    self.quarantine(member, f"run {report.run_id}: {error}")
                    refused.append(report.run_id)
            elif (report.status == "released" and report.rewind == 0
                  and self.leases.finished_under(member.member_id, report.run_id,
                                                 report.lease)):
                # A worker it trusted lied, after the run completed there: from the start.
                self.store.rewind(report.run_id, 0, None)
                self.source.reopen(report.run_id)
                self.store.add_event("run_reopened", worker_id=member.member_id,
                                     run_id=report.run_id)
            else:
                refused.append(report.run_id)
        if refused and member.quarantined is None:
            log.info("refused reports of run(s) %s from %s: not its lease (any more)",
                     refused, member.member_id)
        if member.quarantined is None:
            member.rate = rate
            self._add_events(member, events)
        reply = {"refused": refused}
        if member.quarantined is not None:
            reply["quarantined"] = member.quarantined[:500]
        asked.handle.reply(protocol.pack(self.experiment, "run_report_ack", **reply))

    def _add_events(self, member: Member, events: list[list]) -> None:
        """A member's own events: about no run or one it holds, at most EVENTS_PER_MINUTE
        (and ALL_EVENTS_PER_MINUTE of all members); the rest are counted as refused messages
        are, not stored one by one."""
        now = time.monotonic()
        for kind, detail, worker_id, run_id in events:
            if run_id is not None and not (isinstance(run_id, int) and self.leases.holds_any(
                    member.member_id, run_id)):
                why = "an event about a run it does not hold"
            elif not self.members.may_add_event(member, now):
                why = "events past the per-minute limit"
            else:
                worker = str(worker_id) if worker_id is not None else member.member_id
                if worker != member.member_id:
                    worker = f"{member.member_id}/{worker}"
                self.store.add_event(str(kind)[:64], str(detail)[:500], worker_id=worker[:200],
                                     run_id=run_id)
                continue
            self._count("member event", member.member_id, why, str(kind)[:64])

    def tick(self) -> None:
        """On the loop's thread, every turn: span verdicts, and leases that stalled."""
        for span, verdict in self.verifier.verdicts():
            member = self.members.named(span.member_id)
            if member is None or member.quarantined is not None:
                continue
            if verdict is not None and verdict != NOT_CHECKED:
                member.unverified.setdefault(span.run_id, span.start_step)
                self.quarantine(member, f"run {span.run_id}: its generations from step "
                                f"{span.start_step} to {span.end_step} do not verify: {verdict}")
        for run_id, member_id in self.leases.stalled(self.lease_seconds):
            self.leases.release(run_id)
            self.runs.forget(run_id)
            log.warning("coordinator process %s made no progress on run %d for %.0f s; the "
                        "run goes back to the queue", member_id, run_id, self.lease_seconds)
            self.store.add_event("run_lease_expired", f"no progress for "
                                 f"{self.lease_seconds:.0f} s", worker_id=member_id,
                                 run_id=run_id)

    def quarantine(self, member: Member, reason: str) -> None:
        """Refuse ``member`` from now on and undo its work (leased_run_rows.LeasedRuns.undo)."""
        member.quarantined = reason
        rewound = self.runs.undo(member)
        log.error("coordinator process %s is quarantined: %s; its %d run(s) are computed "
                  "again from before its work", member.member_id, reason, len(rewound))
        self.store.add_event("member_quarantined", f"{reason[:400]}; rewinding run(s) "
                             f"{rewound}", worker_id=member.member_id)

    def stop(self) -> None:
        self.verifier.stop()

    def _count(self, kind: str, sender: str, where: str, example: str) -> None:
        self.rejections.record(kind, sender, where, example)

    def _reject(self, asked: Asked, error: Exception, member_id: str | None = None) -> None:
        """Answer a bad message with an error and count it (per interval, event_queue.py),
        under ``member_id`` or whoever its payload names."""
        sender = sender_of(None if member_id is None else {"member_id": member_id},
                           asked.payload)
        self._count(kind_of(error), sender, asked.kind, str(error))
        asked.handle.refuse(str(error)[:200])

    def status(self) -> dict:
        held = self.leases.held_by()
        alive = {member.member_id: member for member in self.members.alive()}
        names = sorted(set(alive) | set(held) - {FIRST_COORDINATOR})
        return {"members": [{"id": name, "runs": held.get(name, []),
                             "rate": alive[name].rate if name in alive else 0.0}
                            for name in names],
                "quarantined": [m.member_id for m in self.members.quarantined()],
                "verification": {"checked": self.verifier.checked,
                                 "waiting": self.verifier.pending(),
                                 "skipped": self.verifier.skipped},
                "waiting_runs": self.leases.waiting()}
