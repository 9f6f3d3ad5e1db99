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
- The schema is versioned; ``open_database`` applies pending migrations in order.
"""

from __future__ import annotations

import json
import sqlite3
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import sqlite_utils

from bfc.common.errors import StorageError
from bfc.coordinator.records import EvaluationRecord, GenerationRecord, RunConfig

MIGRATIONS_TABLE = "bfc_migrations"
_MIGRATIONS: list[tuple[int, str, Callable[[sqlite_utils.Database], None]]] = []


class DatabaseLockedError(StorageError):
    """Another process holds a write lock on the database for longer than the busy timeout."""


def migration(version: int, name: str):
    """Register a schema migration; versions apply in increasing order, each exactly once."""

    def decorate(function: Callable[[sqlite_utils.Database], None]):
        _MIGRATIONS.append((version, name, function))
        _MIGRATIONS.sort(key=lambda item: item[0])
        return function

    return decorate


@migration(1, "initial schema")
def _initial_schema(db: sqlite_utils.Database) -> None:
    db["experiments"].create(
        {"id": str, "created_at": str, "command": str, "code_version": str, "host": str},
        pk="id",
    )
    db["runs"].create(
        {
            "id": int,
            "experiment_id": str,
            "variant": str,
            "seed": int,
            "sensing": str,
            "generations": int,
            "generations_done": int,
            "status": str,
            "config": str,
            "code_version": str,
            "created_at": str,
            "updated_at": str,
            "finished_at": str,
        },
        pk="id",
        foreign_keys=[("experiment_id", "experiments", "id")],
        not_null={"variant", "seed", "sensing", "status", "generations"},
    )
    db["runs"].create_index(["experiment_id"])
    db["generations"].create(
        {
            "run_id": int,
            "generation": int,
            "score": float,
            "trace_lambda": float,
            "mean_fitness": float,
            "best_fitness": float,
            "mean_return": float,
            "best_return": float,
            "critic_f": float,
            "critic_error": float,
            "train_seconds": float,
        },
        pk=("run_id", "generation"),
        foreign_keys=[("run_id", "runs", "id")],
    )
    db["checkpoints"].create(
        {"run_id": int, "step": int, "created_at": str, "state": bytes},
        pk="run_id",
        foreign_keys=[("run_id", "runs", "id")],
    )
    db["evaluations"].create(
        {
            "run_id": int,
            "episodes": int,
            "mean_return": float,
            "sd_return": float,
            "created_at": str,
        },
        pk="run_id",
        foreign_keys=[("run_id", "runs", "id")],
    )
    db["events"].create(
        {
            "id": int,
            "experiment_id": str,
            "time": str,
            "kind": str,
            "worker_id": str,
            "run_id": int,
            "detail": str,
        },
        pk="id",
    )


@migration(2, "replays: logging teams every K generations, final distributions")
def _replay_tables(db: sqlite_utils.Database) -> None:
    # A logging team is the 4 move and 4 target policies (float32, C order) of one logging
    # episode and its seed (a uint64, stored as its decimal text: SQLite integers are signed);
    # with the run's sensing that is the whole episode (bfc.coordinator.results.replay).
    db["logging_teams"].create(
        {"run_id": int, "generation": int, "seed": str, "move_policies": bytes,
         "target_policies": bytes},
        pk=("run_id", "generation"),
        foreign_keys=[("run_id", "runs", "id")],
    )
    # The final CEM distributions (float64 Dirichlet parameters, C order), for --final replays.
    db["final_distributions"].create(
        {"run_id": int, "move_alpha": bytes, "target_alpha": bytes},
        pk="run_id",
        foreign_keys=[("run_id", "runs", "id")],
    )


def now_text() -> str:
    return (
        time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime())
        + f".{int(time.time() * 1000) % 1000:03d}Z"
    )


def open_database(path: str | Path, busy_timeout_seconds: float = 5.0) -> sqlite_utils.Database:
    """Open (creating if needed) a results database and bring its schema up to date."""
    path = Path(path)
    try:
        connection = sqlite3.connect(str(path), timeout=busy_timeout_seconds, isolation_level=None)
        db = sqlite_utils.Database(connection)
        tables = set(db.table_names())
    except sqlite3.DatabaseError as error:
        raise StorageError(
            f"{path} is not an SQLite database ({error}); refusing to touch it"
        ) from None
    if tables and MIGRATIONS_TABLE not in tables:
        raise StorageError(
            f"{path} is an SQLite database of another application (tables: "
            f"{', '.join(sorted(tables)[:5])}); refusing to touch it"
        )
    try:
        db.enable_wal()
        db.execute("PRAGMA synchronous=NORMAL")
        db.execute("PRAGMA foreign_keys=ON")
        _migrate(db)
    except sqlite3.OperationalError as error:
        if "locked" in str(error):
            raise DatabaseLockedError(f"{path} is locked by another process: {error}") from None
        raise StorageError(f"cannot prepare {path}: {error}") from None
    except sqlite3.DatabaseError as error:
        raise StorageError(f"{path} is damaged ({error}); refusing to touch it") from None
    return db


def _migrate(db: sqlite_utils.Database) -> None:
    if MIGRATIONS_TABLE not in db.table_names():
        db[MIGRATIONS_TABLE].create({"version": int, "name": str, "applied_at": str}, pk="version")
    applied = {row["version"] for row in db[MIGRATIONS_TABLE].rows}
    known = {version for version, _, _ in _MIGRATIONS}
    if applied - known:
        raise StorageError(
            f"database schema version {max(applied)} is newer than this bfc ({max(known)}); "
            "upgrade bfc"
        )
    for version, name, function in _MIGRATIONS:
        if version in applied:
            continue
        with db.atomic():
            function(db)
            db[MIGRATIONS_TABLE].insert(
                {"version": version, "name": name, "applied_at": now_text()}
            )


def schema_version(db: sqlite_utils.Database) -> int:
    return max(row["version"] for row in db[MIGRATIONS_TABLE].rows)


class ResultsStore:
    """The coordinator's buffered writer (see the module contract)."""

    def __init__(self, db: sqlite_utils.Database, experiment_id: str) -> None:
        self.db = db
        self.experiment_id = experiment_id
        self._generation_rows: list[dict[str, Any]] = []
        self._run_updates: dict[int, dict[str, Any]] = {}
        self._events: list[dict[str, Any]] = []
        self._checkpoints: dict[int, dict[str, Any]] = {}
        self._evaluations: dict[int, dict[str, Any]] = {}
        self._replay_rows: list[tuple[str, dict[str, Any]]] = []

    # -- immediate writes (rare) ------------------------------------------------------------------

    def create_experiment(self, command: str, code_version: str, host: str) -> None:
        self._write(
            lambda: self.db["experiments"].insert(
                {
                    "id": self.experiment_id,
                    "created_at": now_text(),
                    "command": command,
                    "code_version": code_version,
                    "host": host,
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
                    "config": json.dumps(asdict(config), sort_keys=True),
                    "code_version": code_version,
                    "created_at": stamp,
                    "updated_at": stamp,
                    "finished_at": None,
                }
                ids.append(int(self.db["runs"].insert(row).last_pk))

        self._write(insert)
        return ids

    # -- resume -------------------------------------------------------------------------------

    def unfinished_runs(self) -> list[tuple[int, str, bytes | None]]:
        """(run id, stored config JSON, latest checkpoint or None) of every run whose status
        is running or interrupted, by id."""
        rows = self.db.query(
            "select runs.id, runs.config, checkpoints.state from runs "
            "left join checkpoints on checkpoints.run_id = runs.id "
            "where runs.status in ('running', 'interrupted') order by runs.id"
        )
        return [(int(row["id"]), row["config"], row["state"]) for row in rows]

    def discard_generations_from(self, run_id: int, generation: int) -> None:
        """Delete the run's rows from ``generation`` on (resume recomputes them)."""
        self._write(lambda: self.db.execute(
            "delete from generations where run_id = ? and generation >= ?", [run_id, generation]
        ))

    # -- buffered writes ------------------------------------------------------------------------

    def add_generation(self, run_id: int, record: GenerationRecord, generations_done: int) -> None:
        row = asdict(record)
        row["run_id"] = run_id
        self._generation_rows.append(row)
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

    def add_final_distributions(self, run_id: int, move_alpha: Any, target_alpha: Any) -> None:
        self._replay_rows.append(("final_distributions", {
            "run_id": run_id, "move_alpha": move_alpha.tobytes(),
            "target_alpha": target_alpha.tobytes()}))

    def add_checkpoint(self, run_id: int, step: int, state: bytes) -> None:
        self._checkpoints[run_id] = {"run_id": run_id, "step": step, "state": state}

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
            or self._replay_rows
        ):
            return
        stamp = now_text()

        def write() -> None:
            if self._generation_rows:
                self.db["generations"].insert_all(self._generation_rows, replace=True)
            for run_id, update in self._run_updates.items():
                self.db["runs"].update(run_id, {**update, "updated_at": stamp})
            if self._events:
                self.db["events"].insert_all(self._events)
            for checkpoint in self._checkpoints.values():
                self.db["checkpoints"].insert({**checkpoint, "created_at": stamp}, replace=True)
            for evaluation in self._evaluations.values():
                self.db["evaluations"].insert({**evaluation, "created_at": stamp}, replace=True)
            for table, row in self._replay_rows:
                self.db[table].insert(row, replace=True)

        self._write(write)
        self._generation_rows.clear()
        self._run_updates.clear()
        self._events.clear()
        self._checkpoints.clear()
        self._evaluations.clear()
        self._replay_rows.clear()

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
