"""The results database: SQLite in WAL mode through sqlite-utils (DESIGN 4).

Contract:
- The coordinator is the only writer, from one thread (its service loop). Readers
  (``bfc-results``, sqlite-utils, Datasette, plain SQL) may read at any time; WAL lets them.
- Writes are buffered and committed together: one transaction covers one or more generations
  of every run, never one episode. ``flush`` is cheap to call often.
- A locked database does not lose data: ``flush`` keeps its buffer and raises
  DatabaseLockedError; the caller retries later.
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
from typing import Any

import sqlite_utils

from bfc.common.errors import BfcError, StorageError
from bfc.coordinator.records import EvaluationRecord, GenerationRecord, RunConfig
from bfc.coordinator.store.run_config import config_from_json, config_to_json
from bfc.coordinator.store.schema import (  # noqa: F401  (the store's public names)
    MIGRATIONS_TABLE,
    DatabaseLockedError,
    now_text,
    open_database,
    schema_version,
)

log = logging.getLogger("bfc.coordinator")
#: a generations row's columns after run_id, in order (GenerationRecord's fields)
GENERATION_COLUMNS = ("generation", "score", "trace_lambda", "mean_fitness", "best_fitness",
                      "mean_return", "best_return", "critic_f", "critic_error", "train_seconds")
_INSERT_GENERATION = (
    f"insert into generations (run_id, {', '.join(GENERATION_COLUMNS)}) "
    f"values ({', '.join('?' * (1 + len(GENERATION_COLUMNS)))})")
#: the columns of a generations row that are a function of the run's config and seed
DETERMINISTIC_FIELDS = ("score", "trace_lambda", "mean_fitness", "best_fitness", "mean_return",
                        "best_return", "critic_f", "critic_error")

class ResultsStore:
    """The coordinator's buffered writer (see the module contract)."""

    def __init__(self, db: sqlite_utils.Database, experiment_id: str) -> None:
        self.db = db
        self.experiment_id = experiment_id
        #: buffered generations rows: (run_id, *GENERATION_COLUMNS) tuples
        self._generation_rows: list[tuple] = []
        self._run_updates: dict[int, dict[str, Any]] = {}
        self._events: list[dict[str, Any]] = []
        self._checkpoints: dict[int, dict[str, Any]] = {}
        self._evaluations: dict[int, dict[str, Any]] = {}
        self._final_states: dict[int, dict[str, Any]] = {}
        #: run id -> the highest generation stored (-1: none); rows at or below it are redone
        #: generations, checked against the stored ones instead of written (see flush)
        self._stored_through: dict[int, int] = {}
        self.verified_rows = 0  #: redone rows found equal to the stored ones
        self.mismatched_rows = 0  #: redone rows that differ (an error and an event each)
        self._replay_rows: list[tuple[str, dict[str, Any]]] = []
        #: run id -> (first generation to delete, the checkpoint to go back to or None)
        self._rewinds: dict[int, tuple[int, tuple[int, bytes] | None]] = {}

    # -- immediate writes (rare) ------------------------------------------------------------------

    def create_experiment(
        self, command: str, code_version: str, host: str, environment: dict | None = None
    ) -> None:
        self._write(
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

        def insert() -> None:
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

        self._write(insert)
        return ids

    def runs_like(self, config: RunConfig) -> list[tuple[int, str]]:
        """(run id, status) of every stored run of exactly ``config`` (any experiment), by id;
        legacy configs (sensing stored as a code) match too."""
        rows = self.db.query(
            "select id, status, config from runs where variant = ? and seed = ? order by id",
            [config.variant, config.seed],
        )
        found = []
        for row in rows:
            try:
                same = config_from_json(row["config"]) == config
            except (TypeError, ValueError, BfcError):
                same = False
            if same:
                found.append((int(row["id"]), row["status"]))
        return found

    def interrupt_new_runs(self) -> int:
        """Mark this experiment's running runs interrupted (stopped while being set up);
        returns how many."""
        self._write(lambda: self.db.execute(
            "update runs set status = 'interrupted', updated_at = ? where experiment_id = ? "
            "and status = 'running'", [now_text(), self.experiment_id]))
        return self.db.execute("select changes()").fetchone()[0]

    # -- the queue of runs (scale-out and resume) -------------------------------------------

    def unfinished_run_ids(self) -> list[int]:
        """Every run whose status is running or interrupted, by id."""
        return [int(row["id"]) for row in self.db.query(
            "select id from runs where status in ('running', 'interrupted') order by id")]

    def unfinished_ids(self, run_ids: list[int]) -> list[int]:
        """Those of ``run_ids`` that are neither completed nor failed."""
        wanted = set(run_ids)
        return [run_id for run_id in self.unfinished_run_ids() if run_id in wanted]

    def experiment_of(self, run_id: int) -> str | None:
        row = next(self.db.query("select experiment_id from runs where id = ?", [run_id]), None)
        return None if row is None else row["experiment_id"]

    def variants_of(self, run_ids: list[int]) -> list[str]:
        wanted = set(run_ids)
        return list(dict.fromkeys(row["variant"] for row in self.db.query(
            "select id, variant from runs order by id") if row["id"] in wanted))

    def failed_ids(self, run_ids: list[int]) -> list[int]:
        wanted = set(run_ids)
        return [int(row["id"]) for row in self.db.query(
            "select id from runs where status = 'failed' order by id") if row["id"] in wanted]

    def run_labels(self, run_ids: list[int]) -> dict[int, tuple[str, int]]:
        """run id -> (variant, seed)."""
        wanted = set(run_ids)
        return {int(row["id"]): (row["variant"], int(row["seed"])) for row in self.db.query(
            "select id, variant, seed from runs order by id") if row["id"] in wanted}

    def planned_generations(self, run_ids: list[int]) -> dict[int, int]:
        wanted = set(run_ids)
        return {int(row["id"]): int(row["generations"]) for row in self.db.query(
            "select id, generations from runs") if row["id"] in wanted}

    def generations_done(self, run_ids: list[int]) -> dict[int, int]:
        """run id -> its generations stored so far (what a progress display starts from);
        one grouped query, whatever the number of runs."""
        stored = {int(row["run_id"]): int(row["n"]) for row in self.db.query(
            "select run_id, count(*) as n from generations group by run_id")}
        return {run_id: stored.get(run_id, 0) for run_id in run_ids}

    def run_config_and_checkpoint(self, run_id: int) -> tuple[str, bytes | None]:
        """The run's stored config (JSON) and its latest checkpoint's bytes, or None."""
        row = next(self.db.query(
            "select runs.config, checkpoints.state from runs left join checkpoints "
            "on checkpoints.run_id = runs.id where runs.id = ?", [run_id]), None)
        if row is None:
            raise StorageError(f"run {run_id} is not in the database")
        return row["config"], row["state"]

    # -- buffered writes ------------------------------------------------------------------------

    def add_generation(self, run_id: int, record: GenerationRecord, generations_done: int) -> None:
        self.add_generation_values(
            run_id, [getattr(record, name) for name in GENERATION_COLUMNS], generations_done)

    def add_generation_values(self, run_id: int, values: list, generations_done: int) -> None:
        """A row given as its values in GENERATION_COLUMNS order (a joined process's report)."""
        self._generation_rows.append((run_id, *values))
        update = self._run_updates.setdefault(run_id, {})
        update["generations_done"] = generations_done

    def set_status(self, run_id: int, status: str) -> None:
        update = self._run_updates.setdefault(run_id, {})
        update["status"] = status
        if status == "completed":
            update["finished_at"] = now_text()

    def add_evaluation(self, run_id: int, record: EvaluationRecord) -> None:
        self._evaluations[run_id] = {"run_id": run_id, **asdict(record)}

    def add_logging_team(
        self, run_id: int, generation: int, move: Any, target: Any, seed: int
    ) -> None:
        """The logging team of ``generation`` (Run.logging_team's arrays and seed)."""
        self._replay_rows.append(("logging_teams", {
            "run_id": run_id, "generation": generation, "seed": str(seed),
            "move_policies": move.tobytes(), "target_policies": target.tobytes()}))

    def add_logging_team_bytes(self, run_id: int, generation: int, seed: str, move: bytes,
                               target: bytes) -> None:
        """A logging team as a joined process reports it (add_logging_team's bytes)."""
        self._replay_rows.append(("logging_teams", {
            "run_id": run_id, "generation": generation, "seed": seed,
            "move_policies": move, "target_policies": target}))

    def add_checkpoint(self, run_id: int, step: int, state: bytes) -> None:
        self._checkpoints[run_id] = {"run_id": run_id, "step": step, "state": state}

    def add_final_state(self, run_id: int, step: int, state: bytes) -> None:
        """A completed run's final state; with it, the flush deletes the run's checkpoint."""
        self._final_states[run_id] = {"run_id": run_id, "step": step, "state": state}

    def add_event(
        self, kind: str, detail: str = "", worker_id: str | None = None, run_id: int | None = None
    ) -> None:
        self._events.append(
            {
                "experiment_id": self.experiment_id,
                "time": now_text(),
                "kind": kind,
                "worker_id": worker_id,
                "run_id": run_id,
                "detail": detail[:2000],
            }
        )

    def pending(self) -> int:
        return len(self._generation_rows) + len(self._run_updates) + len(self._events)

    def flush(self) -> None:
        """Commit everything buffered in one transaction; on failure keep the buffer."""
        if not (
            self._generation_rows
            or self._run_updates
            or self._events
            or self._checkpoints
            or self._evaluations
            or self._final_states
            or self._replay_rows
            or self._rewinds
        ):
            return
        stamp = now_text()

        def write() -> None:
            self._write_rewinds()
            new_rows = self._check_redone(self._generation_rows)
            if new_rows:
                self.db.conn.executemany(_INSERT_GENERATION, new_rows)
            for run_id, update in self._run_updates.items():
                self.db["runs"].update(run_id, {**update, "updated_at": stamp})
            if self._events:
                self.db["events"].insert_all(self._events)
            for checkpoint in self._checkpoints.values():
                self.db["checkpoints"].insert({**checkpoint, "created_at": stamp}, replace=True)
            for evaluation in self._evaluations.values():
                self.db["evaluations"].insert({**evaluation, "created_at": stamp}, replace=True)
            for final in self._final_states.values():
                self.db["final_states"].insert({**final, "created_at": stamp}, replace=True)
                self.db.execute("delete from checkpoints where run_id = ?", [final["run_id"]])
            for table, row in self._replay_rows:
                self.db[table].insert(row, replace=True)

        self._write(write)
        self._generation_rows.clear()
        self._run_updates.clear()
        self._events.clear()
        self._checkpoints.clear()
        self._evaluations.clear()
        self._final_states.clear()
        self._replay_rows.clear()
        self._rewinds.clear()

    # -- rewinds ---------------------------------------------------------------------------

    def rewind(self, run_id: int, generation: int,
               checkpoint: tuple[int, bytes] | None) -> None:
        """The run goes back to before ``generation`` (a worker it trusted was caught lying,
        coordinator/service/verification.py): its rows from ``generation`` on, its logging
        teams, evaluation and final state are deleted, buffered or stored, and computed
        again; its checkpoint becomes ``checkpoint`` ((step, state); None: none)."""
        self._generation_rows = [row for row in self._generation_rows
                                 if row[0] != run_id or row[1] < generation]
        self._replay_rows = [(table, row) for table, row in self._replay_rows
                             if row["run_id"] != run_id or row["generation"] < generation]
        self._evaluations.pop(run_id, None)
        self._final_states.pop(run_id, None)
        self._checkpoints.pop(run_id, None)
        earlier = self._rewinds.get(run_id)
        if earlier is not None and earlier[0] < generation:
            generation, checkpoint = earlier
        self._rewinds[run_id] = (generation, checkpoint)
        update = self._run_updates.setdefault(run_id, {})
        update.update(status="running", generations_done=generation, finished_at=None)

    def _write_rewinds(self) -> None:
        for run_id, (generation, checkpoint) in self._rewinds.items():
            for table in ("generations", "logging_teams"):
                self.db.execute(f"delete from {table} where run_id = ? and generation >= ?",
                                [run_id, generation])
            for table in ("evaluations", "final_states", "checkpoints"):
                self.db.execute(f"delete from {table} where run_id = ?", [run_id])
            if checkpoint is not None:
                self.db["checkpoints"].insert({"run_id": run_id, "step": checkpoint[0],
                                               "state": checkpoint[1],
                                               "created_at": now_text()}, replace=True)
            self._stored_through[run_id] = generation - 1

    def compact(self, least_bytes: int = 1 << 20) -> tuple[int, int]:
        """VACUUM when at least ``least_bytes`` are free pages (deleted checkpoints); returns
        the file's bytes (before, after) as SQLite counts them (pages x page size)."""
        page = self.db.execute("pragma page_size").fetchone()[0]
        before = self.db.execute("pragma page_count").fetchone()[0] * page
        free = self.db.execute("pragma freelist_count").fetchone()[0] * page
        if free >= least_bytes:
            self.db.execute("vacuum")
            self.db.execute("pragma wal_checkpoint(truncate)")
        return before, self.db.execute("pragma page_count").fetchone()[0] * page

    def _check_redone(self, rows: list[tuple]) -> list[tuple]:
        """The rows not stored yet. A row of a generation already stored (a run computed
        again from a checkpoint: resume, or a lost lease) must equal the stored one in every
        deterministic column; it is checked, never overwritten. A mismatch keeps the stored
        row and is logged and recorded as a ``row_mismatch`` event."""
        new_rows = []
        through = self._stored_through
        for row in rows:
            run_id, generation = row[0], row[1]
            if run_id not in through:
                stored = next(self.db.query(
                    "select max(generation) as g from generations where run_id = ?", [run_id]))
                through[run_id] = -1 if stored["g"] is None else stored["g"]
            if generation > through[run_id]:
                new_rows.append(row)
                continue
            stored = next(self.db.query(
                "select * from generations where run_id = ? and generation = ?",
                [run_id, generation]), None)
            if stored is None:  # a gap (or a rolled-back flush): not stored after all
                new_rows.append(row)
                continue
            values = dict(zip(GENERATION_COLUMNS, row[1:], strict=True))
            differing = [name for name in DETERMINISTIC_FIELDS if stored[name] != values[name]]
            if not differing:
                self.verified_rows += 1
                continue
            self.mismatched_rows += 1
            detail = (f"generation {generation} computed again differs from the stored "
                      f"row in {', '.join(differing)}; the stored row is kept")
            log.error("run %d: %s", run_id, detail)
            self.db["events"].insert({"experiment_id": self.experiment_id, "time": now_text(),
                                      "kind": "row_mismatch", "worker_id": None,
                                      "run_id": run_id, "detail": detail})
        for row in new_rows:
            if row[1] > through[row[0]]:
                through[row[0]] = row[1]
        return new_rows

    def _write(self, operation: Callable[[], None]) -> None:
        try:
            with self.db.atomic():
                operation()
        except sqlite3.OperationalError as error:
            if "locked" in str(error) or "busy" in str(error):
                raise DatabaseLockedError(f"results database is locked: {error}") from None
            raise StorageError(f"cannot write results: {error}") from None
        except sqlite3.DatabaseError as error:
            raise StorageError(f"cannot write results: {error}") from None
