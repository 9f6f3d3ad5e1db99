"""The sink contract: where the service loop writes what its runs produce (docs/design.md §1.5
and §6.2).

Two sinks implement :class:`ResultsSink`: :class:`~.results_store.ResultsStore`, the first
coordinator's buffered writer of the results database, and
:class:`~bfc.coordinator.service.remote_sink.RemoteStore`, a joined process's buffer that each
flush sends to the first coordinator as one message of run rows. The loop holds one of them and
calls only these methods, so it never asks which one it has.

What holds for both:
- Every ``add_*``, ``set_status`` and ``rewind`` only buffers; nothing reaches the database
  before a flush. What a caller writes through either sink ends up the same in the first
  coordinator's database (tests/store/test_sink_contract.py checks it, for both).
- Nothing buffered is lost while the database (or the first coordinator) cannot take it: a
  flush that fails keeps the buffer, and a later flush writes it.
- Rows of one run are written in generation order, each generation once; a rewind drops the
  buffered rows from its generation on and deletes the stored ones at the next flush.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

from bfc.coordinator.run_records import EvaluationRecord, GenerationRecord


@runtime_checkable
class ResultsSink(Protocol):
    """The writes of the service loop (see the module docstring for what holds for all)."""

    def add_generation(self, run_id: int, record: GenerationRecord,
                       generations_done: int) -> None:
        """Buffer one row of ``generations``; the run's ``generations_done`` becomes
        ``generations_done`` with it. A row at or below a generation already stored (a redone
        generation) is checked against the stored one, not written twice."""

    def add_logging_team(self, run_id: int, generation: int, move: Any, target: Any,
                         seed: int) -> None:
        """Buffer the logging team of ``generation``: the move and target policies (float32
        arrays, stored as their bytes in C order) and the logging episode's seed."""

    def add_evaluation(self, run_id: int, record: EvaluationRecord) -> None:
        """Buffer the run's final evaluation (one per run; a later one replaces it)."""

    def add_checkpoint(self, run_id: int, step: int, state: bytes) -> None:
        """Buffer the run's checkpoint at ``step`` (one per run; it replaces the stored one)."""

    def add_final_state(self, run_id: int, step: int, state: bytes) -> None:
        """Buffer a completed run's final state; written, it deletes the run's checkpoint."""

    def set_status(self, run_id: int, status: str) -> None:
        """Buffer the run's status (``running``, ``completed``, ``failed``, ``interrupted``
        or, for a joined process, ``released``); ``completed`` stamps ``finished_at``."""

    def add_event(self, kind: str, detail: str = "", worker_id: str | None = None,
                  run_id: int | None = None) -> None:
        """Buffer one row of ``events``. A joined process's events are stored under its member
        id (``member/worker`` when ``worker_id`` names another), with a shorter detail, and
        only as many per minute as the first coordinator allows (member_trust.py)."""

    def rewind(self, run_id: int, generation: int,
               checkpoint: tuple[int, bytes] | None) -> None:
        """The run goes back to before ``generation``: its rows from there on, its logging
        teams from there on, its evaluation and final state are dropped (buffered) and deleted
        (stored) at the next flush; its checkpoint becomes ``checkpoint`` ((step, state), or
        none); it is running again."""

    def release(self, run_id: int, step: int, state: bytes) -> None:
        """Hand the unfinished run back with its state at ``step`` (the process stops before
        it is done): another process, or a later ``resume``, continues it from there."""

    def pending(self) -> int:
        """How many buffered rows and events wait for the next flush."""

    def flush(self) -> None:
        """Write everything buffered. On failure nothing is lost: the buffer is kept for the
        next flush. The local store then raises DatabaseUnwritableError (and paces its tries,
        see ``must_stop``); the remote one logs that the first coordinator cannot be reached
        and returns."""

    def flush_waiting(self, wait_seconds: float | None = None) -> None:
        """The last flush before the process stops: like ``flush``, but the local store tries
        again with backoff for up to ``wait_seconds`` (default: its own) before it raises;
        the remote one tries once, as every flush of it does (its reply waits already)."""

    def must_stop(self) -> bool:
        """True once the rows held while writes fail reach the sink's bound (and from then
        on): the loop stops cleanly. A remote sink has no such bound: always False."""

    def refused(self) -> set[int]:
        """The runs this process must drop because the first coordinator refused their rows
        (it leased them again elsewhere). The caller removes an id once it has dropped that
        run; the local store refuses nothing (an empty set)."""
