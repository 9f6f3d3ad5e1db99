"""The results database: SQLite in WAL mode through sqlite-utils (docs/design.md §4.2).

Contract:
- The coordinator is the only writer, from one thread (its service loop). Readers
  (``bfc-results``, sqlite-utils, Datasette, plain SQL) may read at any time; WAL lets them.
- Writes are buffered and committed together: one transaction covers one or more generations
  of every run, never one episode. ``flush`` is cheap to call often.
- Every write is one BEGIN IMMEDIATE transaction that waits the busy timeout for a lock
  (store/write_retry.py). A locked or full database does not lose data: ``flush`` keeps its
  buffer and raises DatabaseUnwritableError, and the store's WritePause spaces out the next
  tries; ``flush_waiting`` tries with backoff for up to ``wait_seconds``. The buffer may grow
  to ``max_unsaved_rows`` rows meanwhile; then ``must_stop`` says the coordinator stops.
- Under a writer claim (store/writer_claim.py), every transaction first checks that the
  claim is still this process's.
- A file that is not SQLite, or an SQLite file of another application, is refused with
  StorageError and never modified.
- The schema is versioned; ``open_database`` applies pending migrations in order (schema.py).
"""

from __future__ import annotations

import json
import logging
import sqlite3
from collections.abc import Callable, Iterable
from dataclasses import asdict
from operator import attrgetter
from typing import Any

import sqlite_utils

from bfc.common.errors import StorageError
from bfc.coordinator.run_records import EvaluationRecord, GenerationRecord, RunConfig
from bfc.coordinator.store.reads.reader import Reads
from bfc.coordinator.store.redone_rows import (  # noqa: F401  (the store's public names)
    DETERMINISTIC_FIELDS,
    GENERATION_COLUMNS,
    check_redone,
)
from bfc.coordinator.store.run_config import config_to_json
from bfc.coordinator.store.schema import (  # noqa: F401  (the store's public names)
    MIGRATIONS_TABLE,
    DatabaseFullError,
    DatabaseLockedError,
    DatabaseUnwritableError,
    now_text,
    open_database,
    schema_version,
)
from bfc.coordinator.store.write_buffer import WriteBuffer
from bfc.coordinator.store.write_retry import (
    MAX_UNSAVED_ROWS,
    WAIT_SECONDS,
    WritePause,
    retrying,
    transaction,
    unwritable_or_none,
)

log = logging.getLogger("bfc.coordinator")
_INSERT_GENERATION = (
    f"insert into generations (run_id, {', '.join(GENERATION_COLUMNS)}) "
    f"values ({', '.join('?' * (1 + len(GENERATION_COLUMNS)))})")
#: a GenerationRecord's values in GENERATION_COLUMNS order (a tuple)
_ROW_VALUES = attrgetter(*GENERATION_COLUMNS)


class ResultsStore(Reads):
    """The coordinator's buffered writer (see the module contract); the local sink of the
    sink contract (sink.py)."""

    def __init__(self, db: sqlite_utils.Database, experiment_id: str,
                 max_unsaved_rows: int = MAX_UNSAVED_ROWS,
                 wait_seconds: float = WAIT_SECONDS) -> None:
        self.db = db
        self.experiment_id = experiment_id
        self.buffer = WriteBuffer()
        self.max_unsaved_rows = max_unsaved_rows
        self.wait_seconds = wait_seconds
        self.pause = WritePause()
        #: the WriterClaim every write checks, while start or resume runs (writer_claim.py)
        self.writer_claim = None
        #: why the coordinator stops (the bound was reached), once it must
        self.stop_reason: str | None = None
        #: run id -> the highest generation stored (-1: none); rows at or below it are redone
        #: generations, checked against the stored ones instead of written (see flush)
        self._stored_through: dict[int, int] = {}
        self.verified_rows = 0  #: redone rows found equal to the stored ones
        self.mismatched_rows = 0  #: redone rows that differ (an error and an event each)

    # -- immediate writes (rare) ------------------------------------------------------------------

    def create_experiment(
        self, command: str, code_version: str, host: str, environment: dict | None = None
    ) -> None:
        self._write_waiting(
            lambda: self.db["experiments"].insert(
                {
                    "id": self.experiment_id,
                    "created_at": now_text(),
                    "command": command,
                    "code_version": code_version,
                    "host": host,
                    "environment": None if environment is None else json.dumps(
                        environment, sort_keys=True),
                }
            )
        )

    def create_runs(self, configs: Iterable[tuple[RunConfig, str]], code_version: str) -> list[int]:
        """Insert runs (config, sensing name) with status 'running'; returns their ids."""
        ids: list[int] = []

        configs = list(configs)

        def insert() -> None:
            ids.clear()  # a try that was rolled back inserted nothing
            for config, sensing_name in configs:
                stamp = now_text()
                row = {
                    "experiment_id": self.experiment_id,
                    "variant": config.variant,
                    "seed": config.seed,
                    "sensing": sensing_name,
                    "generations": config.generations,
                    "generations_done": 0,
                    "status": "running",
                    "config": config_to_json(config),
                    "code_version": code_version,
                    "created_at": stamp,
                    "updated_at": stamp,
                    "finished_at": None,
                }
                ids.append(int(self.db["runs"].insert(row).last_pk))

        self._write_waiting(insert)
        return ids

    def interrupt_new_runs(self) -> int:
        """Mark this experiment's running runs interrupted (stopped while being set up);
        returns how many."""
        return self._write_waiting(lambda: self.db.execute(
            "update runs set status = 'interrupted', updated_at = ? where experiment_id = ? "
            "and status = 'running'", [now_text(), self.experiment_id]).rowcount)

    # -- the queue of runs (scale-out and resume; the other reads are Reads') ----------

    def run_config_and_checkpoint(self, run_id: int) -> tuple[str, bytes | None]:
        """The run's stored config (JSON) and its latest checkpoint's bytes, or None. What
        the buffer holds is newer: a checkpoint not flushed yet (the database refused the last
        flushes, or the flush is due), or a rewind not flushed yet, which replaces the stored
        checkpoint with its own (or none)."""
        row = next(self.db.query(
            "select runs.config, checkpoints.state from runs left join checkpoints "
            "on checkpoints.run_id = runs.id where runs.id = ?", [run_id]), None)
        if row is None:
            raise StorageError(f"run {run_id} is not in the database")
        held = self.buffer.checkpoints.get(run_id)
        if held is not None:
            return row["config"], held["state"]
        if run_id in self.buffer.rewinds:
            _, restart = self.buffer.rewinds[run_id]
            return row["config"], None if restart is None else restart[1]
        return row["config"], row["state"]

    # -- buffered writes ------------------------------------------------------------------------

    def add_generation(self, run_id: int, record: GenerationRecord, generations_done: int) -> None:
        self.buffer.generation_rows.append((run_id, *_ROW_VALUES(record)))
        update = self.buffer.run_updates.setdefault(run_id, {})
        update["generations_done"] = generations_done

    def set_status(self, run_id: int, status: str) -> None:
        update = self.buffer.run_updates.setdefault(run_id, {})
        update["status"] = status
        if status == "completed":
            update["finished_at"] = now_text()

    def add_evaluation(self, run_id: int, record: EvaluationRecord) -> None:
        self.buffer.evaluations[run_id] = {"run_id": run_id, **asdict(record)}

    def add_logging_team(
        self, run_id: int, generation: int, move: Any, target: Any, seed: int
    ) -> None:
        """The logging team of ``generation`` (Run.logging_team's arrays and seed)."""
        self.buffer.replay_rows.append(("logging_teams", {
            "run_id": run_id, "generation": generation, "seed": str(seed),
            "move_policies": move.tobytes(), "target_policies": target.tobytes()}))

    def add_checkpoint(self, run_id: int, step: int, state: bytes) -> None:
        self.buffer.checkpoints[run_id] = {"run_id": run_id, "step": step, "state": state}

    def add_final_state(self, run_id: int, step: int, state: bytes) -> None:
        """A completed run's final state; with it, the flush deletes the run's checkpoint."""
        self.buffer.final_states[run_id] = {"run_id": run_id, "step": step, "state": state}

    def add_event(
        self, kind: str, detail: str = "", worker_id: str | None = None, run_id: int | None = None
    ) -> None:
        self.buffer.events.append(self._event(kind, detail, worker_id, run_id))

    def release(self, run_id: int, step: int, state: bytes) -> None:
        """The run's state at ``step`` becomes its checkpoint; ``resume`` continues it."""
        self.add_checkpoint(run_id, step, state)

    def refused(self) -> set[int]:
        """Nothing: the first coordinator's runs are its own (the sink contract's refusals
        are a joined process's)."""
        return set()

    def pending(self) -> int:
        return self.buffer.pending()

    def unsaved_rows(self) -> int:
        """Rows held in memory, counted against ``max_unsaved_rows``."""
        return self.buffer.unsaved_rows()

    def must_stop(self) -> bool:
        """True once the rows held while the database refuses writes reach
        ``max_unsaved_rows`` (and from then on): the coordinator stops cleanly."""
        if (self.stop_reason is None and self.pause.error is not None
                and self.unsaved_rows() >= self.max_unsaved_rows):
            self.stop_reason = (
                f"the results database was {self.pause.error.reason} for "
                f"{self.pause.seconds():.0f} s while {self.unsaved_rows()} row(s) waited in "
                f"memory (the bound is {self.max_unsaved_rows}, --max-unsaved-rows)")
            log.error("stopping: %s", self.stop_reason)
        return self.stop_reason is not None

    def interrupt_unfinished(self, run_ids: list[int]) -> None:
        """Mark ``run_ids`` interrupted unless completed or failed (stored, or waiting in the
        buffer to be)."""
        for run_id in self.unfinished_ids(run_ids):
            if self.buffer.run_updates.get(run_id, {}).get("status") not in ("completed",
                                                                              "failed"):
                self.set_status(run_id, "interrupted")

    def paused_text(self) -> str | None:
        """The progress display's line while writes are paused, else None."""
        return self.pause.text(self.unsaved_rows())

    def flush(self) -> None:
        """Commit everything buffered in one transaction; on failure keep the buffer and raise
        DatabaseUnwritableError. While paused, a flush before the next try is due does not
        wait: on a locked database it tries without the busy timeout (it gets in if the lock
        is free now), on a full one it raises at once (a try would write everything again)."""
        if self.pause.due():
            self._flush_now()
        elif isinstance(self.pause.error, DatabaseLockedError):
            self._flush_now(wait_for_lock=False)
        else:
            error = self.pause.error
            raise type(error)(str(error))

    def flush_waiting(self, wait_seconds: float | None = None) -> None:
        """Flush, trying again with backoff for up to ``wait_seconds`` (default: the store's)
        while the database refuses; then raise the last DatabaseUnwritableError (the buffer is
        kept)."""
        wait = self.wait_seconds if wait_seconds is None else wait_seconds
        said = []

        def refused(error: DatabaseUnwritableError) -> None:
            if not said:
                said.append(True)
                log.warning("waiting up to %.0f s for the results database (%s) to write %d "
                            "row(s)", wait, error.reason, self.unsaved_rows())

        retrying(self._flush_now, wait, on_refused=refused)

    def _flush_now(self, wait_for_lock: bool = True) -> None:
        buffer = self.buffer
        if buffer.empty():
            return
        stamp = now_text()
        held = self.unsaved_rows()

        def write() -> tuple[int, int, dict[int, int]]:
            stored_through = self._write_rewinds(dict(self._stored_through))
            new_rows, verified, mismatched, through = check_redone(
                self.db, buffer.generation_rows, stored_through,
                lambda detail, run_id: self._event("row_mismatch", detail, run_id=run_id))
            if new_rows:
                self.db.conn.executemany(_INSERT_GENERATION, new_rows)
            for run_id, update in buffer.run_updates.items():
                self.db["runs"].update(run_id, {**update, "updated_at": stamp})
            events = buffer.events
            if self.pause.active:  # a pause ends: say so where the events are
                events = [*events, self._event("database_paused",
                                               self.pause.event_detail(held))]
            if events:
                self.db["events"].insert_all(events)
            for checkpoint in buffer.checkpoints.values():
                self.db["checkpoints"].insert({**checkpoint, "created_at": stamp}, replace=True)
            for evaluation in buffer.evaluations.values():
                self.db["evaluations"].insert({**evaluation, "created_at": stamp}, replace=True)
            for final in buffer.final_states.values():
                self.db["final_states"].insert({**final, "created_at": stamp}, replace=True)
                self.db.execute("delete from checkpoints where run_id = ?", [final["run_id"]])
            for table, row in buffer.replay_rows:
                self.db[table].insert(row, replace=True)
            return verified, mismatched, through

        try:
            if wait_for_lock:
                verified, mismatched, through = self._write(write)
            else:
                verified, mismatched, through = self._without_busy_timeout(write)
        except DatabaseUnwritableError as error:
            self.pause.refused(error, held, self.max_unsaved_rows, reschedule=wait_for_lock)
            raise
        self.pause.ended(held)
        self.verified_rows += verified
        self.mismatched_rows += mismatched
        self._stored_through = through
        buffer.clear()

    # -- rewinds ---------------------------------------------------------------------------

    def rewind(self, run_id: int, generation: int,
               checkpoint: tuple[int, bytes] | None) -> None:
        """The run goes back to before ``generation`` (a worker it trusted was caught lying,
        coordinator/service/verification.py): its rows from ``generation`` on, its logging
        teams, evaluation and final state are deleted, buffered or stored, and computed
        again; its checkpoint becomes ``checkpoint`` ((step, state); None: none)."""
        buffer = self.buffer
        buffer.generation_rows = [row for row in buffer.generation_rows
                                  if row[0] != run_id or row[1] < generation]
        buffer.replay_rows = [(table, row) for table, row in buffer.replay_rows
                              if row["run_id"] != run_id or row["generation"] < generation]
        buffer.evaluations.pop(run_id, None)
        buffer.final_states.pop(run_id, None)
        buffer.checkpoints.pop(run_id, None)
        buffer.add_rewind(run_id, generation, checkpoint)
        update = buffer.run_updates.setdefault(run_id, {})
        update.update(status="running", generations_done=generation, finished_at=None)

    def _write_rewinds(self, stored_through: dict[int, int]) -> dict[int, int]:
        """Inside the flush's transaction, before its rows: the buffered rewinds; returns
        ``stored_through`` as they leave it."""
        for run_id, (generation, checkpoint) in self.buffer.rewinds.items():
            for table in ("generations", "logging_teams"):
                self.db.execute(f"delete from {table} where run_id = ? and generation >= ?",
                                [run_id, generation])
            for table in ("evaluations", "final_states", "checkpoints"):
                self.db.execute(f"delete from {table} where run_id = ?", [run_id])
            if checkpoint is not None:
                self.db["checkpoints"].insert({"run_id": run_id, "step": checkpoint[0],
                                               "state": checkpoint[1],
                                               "created_at": now_text()}, replace=True)
            stored_through[run_id] = generation - 1
        return stored_through

    def compact(self, least_bytes: int = 1 << 20) -> tuple[int, int]:
        """VACUUM when at least ``least_bytes`` are free pages (deleted checkpoints); returns
        the file's bytes (before, after) as SQLite counts them (pages x page size). A locked
        or full database is left as it is."""
        page = self.db.execute("pragma page_size").fetchone()[0]
        before = self.db.execute("pragma page_count").fetchone()[0] * page
        free = self.db.execute("pragma freelist_count").fetchone()[0] * page
        if free >= least_bytes:
            try:
                self.db.execute("vacuum")
                self.db.execute("pragma wal_checkpoint(truncate)")
            except sqlite3.OperationalError as error:
                if unwritable_or_none(error, "vacuum") is None:
                    raise StorageError(f"cannot compact the database: {error}") from None
                log.warning("database not compacted: %s", error)
        return before, self.db.execute("pragma page_count").fetchone()[0] * page

    def _event(self, kind: str, detail: str, worker_id: str | None = None,
               run_id: int | None = None) -> dict[str, Any]:
        """One row of ``events``, stamped now (its detail cut to 2000 characters)."""
        return {"experiment_id": self.experiment_id, "time": now_text(), "kind": kind,
                "worker_id": worker_id, "run_id": run_id, "detail": detail[:2000]}

    def _write(self, operation: Callable[[], Any]) -> Any:
        """``operation()`` in one BEGIN IMMEDIATE transaction, under the writer claim if any."""

        def guarded() -> Any:
            if self.writer_claim is not None:
                self.writer_claim.check(self.db)
            return operation()

        return transaction(self.db, guarded)

    def _without_busy_timeout(self, operation: Callable[[], Any]) -> Any:
        """``_write`` that fails at once if another process holds the lock."""
        timeout = self.db.execute("pragma busy_timeout").fetchone()[0]
        self.db.execute("pragma busy_timeout = 0")
        try:
            return self._write(operation)
        finally:
            self.db.execute(f"pragma busy_timeout = {int(timeout)}")

    def write_waiting(self, operation: Callable[[], Any]) -> Any:
        """A rare write of its own (store/study_records.py), as :meth:`_write_waiting`."""
        return self._write_waiting(operation)

    def _write_waiting(self, operation: Callable[[], Any]) -> Any:
        """``_write``, trying again with backoff for up to ``wait_seconds`` (rare writes of
        start-up and stop, which the service loop does not wait for)."""
        return retrying(lambda: self._write(operation), self.wait_seconds)
