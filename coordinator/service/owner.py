"""The first coordinator's side of scale-out: the queue of runs and what members report.

:class:`OwnerSource` is the run source of the first coordinator's own loop: it takes runs from
the queue (:class:`~bfc.coordinator.service.run_leases.RunLeases`) as the member ``owner``,
restoring each from its latest checkpoint, so at most ``max_active_runs`` are in memory.

:class:`Owner` answers the joined coordinators on the loop's thread: run leases, run reports
(rows, evaluations, checkpoints, statuses; accepted only under a lease the member holds), and
the members' liveliness. It alone writes the store.
"""

from __future__ import annotations

import logging

import zenoh

from bfc.common import protocol
from bfc.common import run_protocol as rp
from bfc.common.errors import ProtocolError
from bfc.coordinator.records import EvaluationRecord
from bfc.coordinator.run import Run
from bfc.coordinator.service.dispatch import payload_of
from bfc.coordinator.service.rejections import Rejections, kind_of, sender_of
from bfc.coordinator.service.run_leases import OWNER, RunLeases
from bfc.coordinator.store.results_store import ResultsStore
from bfc.coordinator.store.resume import restore_run

log = logging.getLogger("bfc.coordinator")


class OwnerSource:
    """Runs for the first coordinator's own loop, and the progress of every run."""

    def __init__(self, store: ResultsStore, run_ids: list[int]) -> None:
        self.store = store
        planned = store.planned_generations(run_ids)
        self.total: dict[int, int] = planned
        self.done: dict[int, int] = store.generations_done(run_ids)
        self.baseline = sum(self.done.values())  #: generations stored before this process
        self.labels: dict[int, tuple[str, int]] = store.run_labels(run_ids)
        unfinished = store.unfinished_ids(run_ids)
        self.leases = RunLeases(unfinished)

    def take(self, count: int) -> list[Run]:
        runs = []
        for run_id, _ in self.leases.lease(OWNER, count):
            config_text, blob = self.store.run_config_and_checkpoint(run_id)
            runs.append(restore_run(run_id, config_text, blob))
        return runs

    def finished(self) -> bool:
        return self.leases.all_finished()

    def done_with(self, run: Run) -> None:
        self.leases.finish(run.run_id)

    def note(self, run_id: int, generations_done: int) -> None:
        self.done[run_id] = generations_done

    def reopen(self, run_id: int) -> None:
        """A run finished here is computed again from the start (verification.py)."""
        self.done[run_id] = 0
        self.leases.reopen(run_id)


class Owner:
    """Answers run leases and run reports; tracks the members' liveliness."""

    def __init__(self, experiment: str, source: OwnerSource, store: ResultsStore) -> None:
        self.experiment = experiment
        self.source = source
        self.leases = source.leases
        self.store = store
        self.members: set[str] = set()
        self.rates: dict[str, float] = {}  #: member -> its generations/s, from its reports

    def declare(self, session: zenoh.Session, on_lease, on_report, on_member) -> list:
        exp = self.experiment
        return [
            session.declare_queryable(rp.key_run_lease(exp), on_lease),
            session.declare_queryable(rp.key_run_report(exp), on_report),
            session.liveliness().declare_subscriber(rp.key_members(exp), on_member,
                                                    history=True),
        ]

    def member_changed(self, key: str, kind: zenoh.SampleKind) -> None:
        member = key.rsplit("/", 1)[-1]
        if kind == zenoh.SampleKind.PUT:
            if member not in self.members:
                self.members.add(member)
                log.info("coordinator process %s joined", member)
                self.store.add_event("member_joined", worker_id=member)
            return
        self.members.discard(member)
        self.rates.pop(member, None)
        lost = self.leases.member_lost(member)
        log.warning("coordinator process %s left; its %d run(s) go back to the queue",
                    member, len(lost))
        self.store.add_event("member_lost", ",".join(map(str, lost)), worker_id=member)

    def answer_lease(self, query: zenoh.Query, finishing: bool = False) -> None:
        body = None
        try:
            body = protocol.unpack(payload_of(query), self.experiment)
            if body["type"] != "run_lease_request":
                raise ProtocolError(f"unexpected {body['type'][:64]!r} on the lease key")
            member = protocol.decode_worker_id({"worker_id": body.get("member_id")})
            count = body.get("count")
            if not isinstance(count, int) or not 0 <= count <= rp.MAX_RUNS_PER_MESSAGE:
                raise ProtocolError("field 'count' must be a small non-negative integer")
        except ProtocolError as error:
            self._reject(query, "run lease", error, body)
            return
        leased = []
        if member in self.members and not finishing:
            for run_id, token in self.leases.lease(member, count):
                config_text, blob = self.store.run_config_and_checkpoint(run_id)
                leased.append(rp.LeasedRun(run_id, token, config_text, blob))
                self.store.add_event("run_leased", f"run {run_id}", worker_id=member,
                                     run_id=run_id)
        finished = finishing or self.leases.all_finished()
        query.reply(rp.key_run_lease(self.experiment),
                    rp.encode_lease(self.experiment, leased, finished))
        query.drop()

    def receive_report(self, query: zenoh.Query) -> None:
        body = None
        try:
            body = protocol.unpack(payload_of(query), self.experiment)
            if body["type"] != "run_report":
                raise ProtocolError(f"unexpected {body['type'][:64]!r} on the report key")
            member, rate, reports, events = rp.decode_report(body)
        except ProtocolError as error:
            self._reject(query, "run report", error, body)
            return
        refused = []
        for report in reports:
            if member in self.members and self.leases.holds(member, report.run_id,
                                                            report.lease):
                self._apply(member, report)
            elif (member in self.members and report.status == "released"
                  and report.rewind == 0
                  and self.leases.finished_under(member, report.run_id, report.lease)):
                self.store.rewind(report.run_id, 0, None)  # its results were not all right
                self.source.reopen(report.run_id)
                self.store.add_event("run_reopened", worker_id=member, run_id=report.run_id)
            else:
                refused.append(report.run_id)
        if refused:
            log.info("refused reports of run(s) %s from %s: not its lease (any more)",
                     refused, member)
        if member in self.members:
            self.rates[member] = rate
            for kind, detail, worker_id, run_id in events:
                self.store.add_event(str(kind)[:64], str(detail)[:2000],
                                     worker_id=None if worker_id is None else str(worker_id),
                                     run_id=run_id if isinstance(run_id, int) else None)
        query.reply(rp.key_run_report(self.experiment),
                    protocol.pack(self.experiment, "run_report_ack", refused=refused))
        query.drop()

    def _apply(self, member: str, report: rp.RunReport) -> None:
        run_id = report.run_id
        if report.rewind is not None:
            self.store.rewind(run_id, report.rewind, None)
            self.source.note(run_id, report.rewind)
        for row in report.rows:  # checked by decode_report: ROW_FIELDS, typed
            self.store.add_generation_values(run_id, row, report.generations_done)
        if report.rows:
            self.source.note(run_id, report.generations_done)
        if report.checkpoint is not None:
            self.store.add_checkpoint(run_id, report.checkpoint[0], report.checkpoint[1])
        for generation, seed, move, target in report.logging_teams:
            self.store.add_logging_team_bytes(run_id, generation, seed, move, target)
        if report.final_state is not None:
            self.store.add_final_state(run_id, report.final_state[0], report.final_state[1])
        if report.evaluation is not None:
            episodes, mean, sd = report.evaluation
            self.store.add_evaluation(run_id, EvaluationRecord(episodes, mean, sd))
        if report.status in ("completed", "failed"):
            self.store.set_status(run_id, report.status)
            self.leases.finish(run_id)
        elif report.status == "released":
            self.leases.release(run_id)
            self.store.add_event("run_released", worker_id=member, run_id=run_id)

    #: where refused messages are counted; the Coordinator gives its own (rejections.py)
    rejections: Rejections | None = None

    def _reject(self, query: zenoh.Query, where: str, error: Exception,
                body: dict | None = None) -> None:
        """Answer a bad message with an error and count it (per interval, rejections.py)."""
        if self.rejections is None:  # an Owner used on its own
            self.rejections = Rejections()
        self.rejections.record(kind_of(error), sender_of(body, query.payload), where,
                               str(error))
        query.reply_err(protocol.pack(self.experiment, "error", reason=str(error)[:200]))
        query.drop()

    def status(self) -> dict:
        held = self.leases.held_by()
        return {"members": [{"id": member, "runs": held.get(member, []),
                             "rate": self.rates.get(member, 0.0)}
                            for member in sorted(self.members | set(held) - {OWNER})],
                "waiting_runs": self.leases.waiting()}
