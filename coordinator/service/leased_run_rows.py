"""The runs the first coordinator has leased to members: what it accepts of the run rows they
send, and what it undoes when a member turns out wrong (docs/design.md §7.3 and §7.5).

:class:`LeasedRuns` keeps, for each run a member holds, the lease's start (the checkpoint it
went out with), where its rows have reached, and the open :class:`~.span_checks.Span`. A
message of run rows is checked first (run_rows_checks.py; a checkpoint is decoded and validated
as ``resume`` would load it), then written to the store (the sink contract's ``add_*``, as the
first coordinator writes its own runs). Each checkpoint or final state a member sends closes
a span; the span policy chooses which are computed again (span_checks.py).

:meth:`LeasedRuns.undo` is what a quarantine does to a member's work: every run it computed
goes back to a point before its work. A run it holds now restarts from its lease's start;
one it computed earlier (since handed back, completed, or held by another process) restarts
from generation 0, the last point this process can vouch for without keeping every
checkpoint. Determinism makes the recomputed rows exact.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import msgpack
import numpy as np

from bfc.common import run_protocol as rp
from bfc.common.constants import N_MOVES, N_OBS, N_ROVERS, N_TARGET_TYPES
from bfc.common.errors import BfcError
from bfc.coordinator import run_checkpoints as checkpoint
from bfc.coordinator.run_records import EvaluationRecord, GenerationRecord
from bfc.coordinator.service.member_trust import Member
from bfc.coordinator.service.run_leases import FIRST_COORDINATOR, RunLeases
from bfc.coordinator.service.run_rows_checks import LeaseView, RunRowsRefused, check_run_rows
from bfc.coordinator.service.span_checks import Span, SpanPolicy, SpanVerifier
from bfc.coordinator.store.final_state import check_final
from bfc.coordinator.store.run_config import config_from_json

log = logging.getLogger("bfc.coordinator")


def step_of(blob: bytes | None) -> int:
    """The step a stored checkpoint is at (0 for none)."""
    if blob is None:
        return 0
    return int(msgpack.unpackb(blob, raw=False)["step"])


#: bytes of a logging team's move and target policies (float32[4, 80, 5] and [4, 80, 4])
_TEAM_BYTES = (4 * N_ROVERS * N_OBS * N_MOVES, 4 * N_ROVERS * N_OBS * N_TARGET_TYPES)


_new = object.__new__


def record_of(row: list) -> GenerationRecord:
    """The GenerationRecord of a wire row (rp.ROW_FIELDS, its fields in order), equal to
    ``GenerationRecord(*row)`` but made in half the time: the frozen dataclass's __init__
    sets each field through object.__setattr__, a tenth of what the first coordinator spends
    on a member's row (bench/scale.py absorb)."""
    record = _new(GenerationRecord)
    record.__dict__.update(zip(rp.ROW_FIELDS, row, strict=True))
    return record


def _check_logging_teams(run_rows: rp.RunRows) -> None:
    """A logging team is stored as the first coordinator's own would be: policies of the
    right size, and a seed written as ``str`` writes an unsigned 64-bit integer."""
    for generation, seed, move, target in run_rows.logging_teams:
        if (len(move), len(target)) != _TEAM_BYTES:
            raise RunRowsRefused(f"logging team of generation {generation}: policies of "
                                f"{len(move)} and {len(target)} bytes")
        if not (seed.isascii() and seed.isdigit() and str(int(seed)) == seed
                and int(seed) < 2**64):
            raise RunRowsRefused(f"logging team of generation {generation}: seed {seed[:24]!r}")


@dataclass
class HeldRun:
    member_id: str
    config_text: str
    start: tuple[int, bytes | None]  #: (step, checkpoint) the lease started from
    view: LeaseView
    span: Span | None
    evaluated: bool = False
    final: bool = False


class LeasedRuns:
    def __init__(self, leases: RunLeases, store, source, policy: SpanPolicy,
                 verifier: SpanVerifier) -> None:
        self.leases = leases
        self.store = store
        self.source = source
        self.policy = policy
        self.verifier = verifier
        self.held: dict[int, HeldRun] = {}
        #: called with a run id this process holds itself, to compute again from generation 0
        self.revoke_own: Callable[[int], None] | None = None

    def leased(self, member: Member, run_id: int, token: str, config_text: str,
               blob: bytes | None) -> None:
        config = config_from_json(config_text)
        step = step_of(blob)
        done = min(max(0, step - 1), config.generations)
        self.held[run_id] = HeldRun(
            member.member_id, config_text, (step, blob), LeaseView(config, done, done),
            Span(member.member_id, run_id, token, config_text, step, blob))

    def forget(self, run_id: int) -> None:
        """The member lost the run (it left, or its lease stalled)."""
        held = self.held.pop(run_id, None)
        if held is not None:
            self._drop_unchecked(run_id, held)

    def _drop_unchecked(self, run_id: int, held: HeldRun) -> None:
        """A lease ends before its run completed: the rows it wrote past the run's latest
        checkpoint are in no closed span, so never verified, and whoever computes the run
        next starts from that checkpoint. They are deleted and computed again, not kept (a
        redone row that differs keeps the stored one, store/redone_rows.py)."""
        _, blob = self.store.run_config_and_checkpoint(run_id)
        step = step_of(blob)
        generation = min(max(0, step - 1), held.view.config.generations)
        if held.view.next_generation > generation:
            self.store.rewind(run_id, generation, None if blob is None else (step, blob))
            self.source.note(run_id, generation)

    # -- run rows of a run the member holds ----------------------------------------------------

    def accept(self, member: Member, run_rows: rp.RunRows) -> None:
        """Check ``run_rows`` and write them; RunRowsRefused (nothing written) if they break a
        rule."""
        held = self.held.get(run_rows.run_id)
        if held is None or held.member_id != member.member_id:
            raise RunRowsRefused(f"run {run_rows.run_id} has no lease record")
        config = held.view.config
        expected = check_run_rows(run_rows, held.view)
        _check_logging_teams(run_rows)
        if run_rows.checkpoint is not None:
            try:
                checkpoint.load(run_rows.run_id, config, run_rows.checkpoint[1])
            except BfcError as error:
                raise RunRowsRefused(f"checkpoint refused: {error}") from None
        if run_rows.final_state is not None:
            try:
                check_final(run_rows.run_id, config, run_rows.final_state[1])
            except BfcError as error:
                raise RunRowsRefused(f"final state refused: {error}") from None
        evaluated = held.evaluated or run_rows.evaluation is not None
        final = held.final or run_rows.final_state is not None
        if run_rows.status == "completed" and not (
                final and (evaluated or config.evaluation_episodes == 0)):
            raise RunRowsRefused("completed without its final state and evaluation")
        held.view.next_generation = expected
        held.evaluated, held.final = evaluated, final
        if (run_rows.rows or run_rows.checkpoint or run_rows.final_state
                or run_rows.rewind is not None):
            member.unverified.setdefault(run_rows.run_id, held.start[0])  # it wrote to the run
        self._write(member, run_rows)
        self._follow_span(member, held, run_rows)
        if run_rows.rows:
            self.leases.progressed(run_rows.run_id)
        if run_rows.status in ("completed", "failed", "released"):
            self._close_lease(member, held, run_rows)

    def _write(self, member: Member, run_rows: rp.RunRows) -> None:
        run_id, store = run_rows.run_id, self.store
        if run_rows.rewind is not None:
            store.rewind(run_id, run_rows.rewind, None)
            self.source.note(run_id, run_rows.rewind)
        for row in run_rows.rows:
            store.add_generation(run_id, record_of(row), run_rows.generations_done)
        if run_rows.rows:
            self.source.note(run_id, run_rows.generations_done)
        if run_rows.checkpoint is not None:
            store.add_checkpoint(run_id, run_rows.checkpoint[0], run_rows.checkpoint[1])
        for generation, seed, move, target in run_rows.logging_teams:
            store.add_logging_team(run_id, generation, np.frombuffer(move, np.float32),
                                   np.frombuffer(target, np.float32), int(seed))
        if run_rows.final_state is not None:
            store.add_final_state(run_id, run_rows.final_state[0], run_rows.final_state[1])
        if run_rows.evaluation is not None:
            episodes, mean, sd = run_rows.evaluation
            store.add_evaluation(run_id, EvaluationRecord(episodes, mean, sd))
        if run_rows.status == "completed":
            store.set_status(run_id, "completed")

    def _follow_span(self, member: Member, held: HeldRun, run_rows: rp.RunRows) -> None:
        span = held.span
        if run_rows.rewind is not None:
            # Undone inside the member (a worker of its own lied): the open span restarts at
            # the member's next checkpoint; its work stays among what a quarantine undoes.
            held.span = span = None
        if span is not None:
            span.rows.extend(run_rows.rows)
            if run_rows.evaluation is not None:
                span.evaluation = run_rows.evaluation
        if run_rows.final_state is not None and span is not None:
            span.end_step, span.final_state = run_rows.final_state
            self._close_span(member, span)
            held.span = None
        elif run_rows.checkpoint is not None:
            step, blob = run_rows.checkpoint
            boundary = max(0, step - 1)
            if span is not None:
                later = [row for row in span.rows if row[0] >= boundary]
                span.rows = [row for row in span.rows if row[0] < boundary]
                span.end_step, span.end_state = step, blob
                self._close_span(member, span)
            else:
                later = [row for row in run_rows.rows if row[0] >= boundary]
            held.span = Span(member.member_id, run_rows.run_id, span.lease if span else "",
                             held.config_text, step, blob, later)

    def _close_span(self, member: Member, span: Span) -> None:
        before = member.spans_closed
        member.spans_closed += 1
        if self.policy.should_check(before):
            self.verifier.submit(span, must=before < self.policy.probation)

    def _close_lease(self, member: Member, held: HeldRun, run_rows: rp.RunRows) -> None:
        run_id = run_rows.run_id
        self.held.pop(run_id, None)
        if run_rows.status != "completed":
            self._drop_unchecked(run_id, held)
        if run_rows.status == "completed":
            self.leases.finish(run_id)
        elif run_rows.status == "released":
            self.leases.release(run_id)
            self.store.add_event("run_released", worker_id=member.member_id, run_id=run_id)
        else:  # failed: only a failure the first coordinator sees itself fails a run
            self.leases.release(run_id)
            self.leases.owner_only(run_id)
            log.warning("coordinator process %s says run %d failed; this process computes "
                        "it again itself", member.member_id, run_id)
            self.store.add_event("member_run_failed", "computed again by the first "
                                 "coordinator", worker_id=member.member_id, run_id=run_id)

    # -- undoing a member's work --------------------------------------------------------------

    def undo(self, member: Member) -> list[int]:
        """Every run ``member`` wrote to goes back to before its work, and those it holds
        without having written go back to the queue as they are; returns the rewound ids."""
        rewound = []
        for run_id, held in list(self.held.items()):
            if held.member_id == member.member_id and run_id not in member.unverified:
                self.held.pop(run_id)  # held, but nothing of it written: handed back as is
                self.leases.release(run_id)
        for run_id, _ in sorted(member.unverified.items()):
            held = self.held.get(run_id)
            lease = self.leases.lease_of(run_id)
            if held is not None and held.member_id == member.member_id:
                step, blob = held.start
                self.held.pop(run_id)
                self.leases.release(run_id)
                generation = min(max(0, step - 1), held.view.config.generations)
                self._rewind(run_id, generation if blob is not None else 0,
                             None if blob is None else (step, blob))
            elif lease is not None and lease.member == FIRST_COORDINATOR:
                if self.revoke_own is not None:
                    self.revoke_own(run_id)  # rewinds it once its apply is over
            else:
                if lease is not None:  # another member's, built on this one's work
                    self.held.pop(run_id, None)
                    self.leases.release(run_id)
                state = self.leases.state_of(run_id)
                self._rewind(run_id, 0, None)
                if state in ("finished", "unknown"):
                    self.source.reopen(run_id)
            rewound.append(run_id)
        member.unverified.clear()
        return rewound

    def _rewind(self, run_id: int, generation: int,
                restart: tuple[int, bytes] | None) -> None:
        self.store.rewind(run_id, generation, restart)
        self.source.note(run_id, generation)
        self.store.add_event("run_rewound", f"to generation {generation} (a quarantined "
                             "coordinator process computed it)", run_id=run_id)
