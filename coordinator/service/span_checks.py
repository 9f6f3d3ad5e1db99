"""Members' work verified, not trusted: spans of generations computed again (docs/design.md §7.4).

A run is a pure function of its config and seed, so the generations a member computed from one
checkpoint to the next (a *span*) can be computed again from the checkpoint at its start: the
rows must come out the same, and so must the state at its end (its digest, which leaves out
the wall-clock ``train_seconds``), or, for a span that ends the run, the final distributions
and the evaluation.

:class:`SpanPolicy` says which spans are checked: every span of a member's first
``probation`` spans, then a random ``fraction`` of them, drawn from the operating system's
random source, so a member cannot tell which of its spans will be checked. (A seed makes the
draws repeatable, for tests.) :class:`SpanVerifier` computes the chosen spans on one thread of
the first coordinator, at the pace its cores allow, and hands back each verdict; run_lending.py
quarantines a member whose span does not verify. What this costs is in bench/README.md
("member verification").
"""

from __future__ import annotations

import logging
import math
import queue
import random
import threading
import time
from dataclasses import dataclass, field

from bfc.common import run_protocol as rp
from bfc.common.errors import BfcError
from bfc.coordinator import run_checkpoints as checkpoint
from bfc.coordinator.run_checkpoints import dump_final, restore_run
from bfc.coordinator.service.rollout_threads import roll_out

log = logging.getLogger("bfc.coordinator")

#: every span of a member's first spans is checked
PROBATION_SPANS = 2
#: after probation, the share of a member's spans checked
CHECK_FRACTION = 1 / 40
#: spans waiting to be checked at most; past it, spans drawn at random are not checked (their
#: count is in the status), while probation spans always are
MAX_QUEUED_SPANS = 64
_TRAIN_SECONDS = rp.ROW_FIELDS.index("train_seconds")


@dataclass
class Span:
    """Generations a member computed under one lease, from one checkpoint to the next."""

    member_id: str
    run_id: int
    lease: str
    config: str  #: the run's stored config JSON
    start_step: int
    start_state: bytes | None  #: the checkpoint it started from (None: generation 0)
    rows: list[list] = field(default_factory=list)
    end_step: int = 0
    end_state: bytes | None = None  #: the member's checkpoint at its end, or
    final_state: bytes | None = None  #: the final distributions, when it ended the run
    evaluation: list | None = None


class SpanPolicy:
    def __init__(self, probation: int = PROBATION_SPANS, fraction: float = CHECK_FRACTION,
                 seed: int | None = None) -> None:
        if probation < 0 or not 0.0 <= fraction <= 1.0:
            raise ValueError("probation must be >= 0 and the fraction in [0, 1]")
        self.probation = probation
        self.fraction = fraction
        self._chooser = random.SystemRandom() if seed is None else random.Random(seed)

    def should_check(self, spans_closed_before: int) -> bool:
        if spans_closed_before < self.probation:
            return True
        return self._chooser.random() < self.fraction


def same_row(ours: list, theirs: list) -> bool:
    """Every value equal, bit for bit, but the wall-clock train_seconds."""
    for index, (a, b) in enumerate(zip(ours, theirs, strict=True)):
        if index == _TRAIN_SECONDS:
            continue
        if a is None or b is None:
            if a is not b:
                return False
        elif not (a == b or (isinstance(a, float) and math.isnan(a) and math.isnan(b))):
            return False
    return True


def verify(span: Span) -> str | None:
    """None if the span computes again to what the member said; else what differs."""
    try:
        run = restore_run(span.run_id, span.config, span.start_state)
    except BfcError as error:
        return f"its start cannot be restored ({error})"
    rows = []
    while run.step < span.end_step and not run.finished:
        record = run.apply(roll_out(run.next_batch()))
        if record is not None:
            rows.append(rp.row_of(record))
    if len(rows) != len(span.rows):
        return f"{len(rows)} rows computed, {len(span.rows)} reported"
    for ours, theirs in zip(rows, span.rows, strict=True):
        if not same_row(ours, theirs):
            return f"generation {ours[0]} differs (score {ours[1]}, reported {theirs[1]})"
    if span.end_state is not None:
        theirs = checkpoint.state_digest(span.end_state)
        if checkpoint.state_digest(checkpoint.dump(run)) != theirs:
            return f"the state at step {span.end_step} differs"
    if span.final_state is not None and dump_final(run) != span.final_state:
        return "the final distributions differ"
    if span.evaluation is not None:
        ours_evaluation = run.evaluation
        if ours_evaluation is None or [ours_evaluation.episodes, ours_evaluation.mean_return,
                                       ours_evaluation.sd_return] != span.evaluation:
            return "the evaluation differs"
    return None


#: the verdict of a span this process could not check (a fault of its own, logged)
NOT_CHECKED = "not checked"


class SpanVerifier:
    """Checks spans on a thread of its own; :meth:`verdicts` hands back (span, verdict):
    None if it verified, :data:`NOT_CHECKED`, or what differs. :meth:`submit`,
    :meth:`verdicts` and :meth:`idle` are the service loop's thread's."""

    def __init__(self) -> None:
        self._queue: queue.Queue[Span | None] = queue.Queue()
        self._verdicts: queue.Queue[tuple[Span, str | None]] = queue.Queue()
        self._thread: threading.Thread | None = None
        self.skipped = 0  #: spans drawn for a check but not checked (the queue was full)
        self.checked = 0
        self.cpu_seconds = 0.0  #: thread CPU time spent checking
        self._outstanding = 0  #: spans submitted whose verdict was not handed back yet

    def submit(self, span: Span, must: bool) -> bool:
        if not must and self._queue.qsize() >= MAX_QUEUED_SPANS:
            self.skipped += 1
            return False
        if self._thread is None:
            self._thread = threading.Thread(target=self._work, name="bfc-span-checks",
                                            daemon=True)
            self._thread.start()
        self._queue.put(span)
        self._outstanding += 1
        return True

    def pending(self) -> int:
        return self._queue.qsize()

    def idle(self) -> bool:
        """No span waiting, being checked, or with a verdict not handed back yet."""
        return self._outstanding == 0

    def verdicts(self) -> list[tuple[Span, str | None]]:
        done = []
        while True:
            try:
                done.append(self._verdicts.get_nowait())
            except queue.Empty:
                self._outstanding -= len(done)
                return done

    def stop(self) -> None:
        if self._thread is not None:
            self._queue.put(None)

    def _work(self) -> None:
        while True:
            span = self._queue.get()
            if span is None:
                return
            started = time.thread_time()
            try:
                reason = verify(span)
            except Exception:  # a fault here must not stop the first coordinator
                log.exception("checking a span of run %d failed", span.run_id)
                reason = NOT_CHECKED
            self.cpu_seconds += time.thread_time() - started
            self.checked += 1
            self._verdicts.put((span, reason))
