"""The results database's schema and how a file is opened (docs/design.md §4.1).

Migrations are numbered and applied in order to a file that has fewer (``bfc_migrations``
records which); a file of another application, or a damaged one, is refused untouched.
ResultsStore (results_store.py) is the one writer of an open database.
"""

from __future__ import annotations

import sqlite3
import time
from collections.abc import Callable
from pathlib import Path

import sqlite_utils

from bfc.common.errors import StorageError
from bfc.coordinator.store import health
from bfc.coordinator.store.write_retry import (  # noqa: F401  (the errors' old home)
    DatabaseFullError,
    DatabaseLockedError,
    DatabaseUnwritableError,
    retrying,
    transaction,
    unwritable_or_none,
)

MIGRATIONS_TABLE = "bfc_migrations"
_MIGRATIONS: list[tuple[int, str, Callable[[sqlite_utils.Database], None]]] = []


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


@migration(2, "experiment environment; final states of completed runs")
def _environment_and_final_states(db: sqlite_utils.Database) -> None:
    # The versions of Python, numpy, numba, zenoh... and the machine of each experiment (JSON).
    db["experiments"].add_column("environment", str)
    # What a completed run keeps instead of its checkpoint: the final distributions (a few KB),
    # enough to evaluate or replay the run's result (store/final_state.py).
    db["final_states"].create(
        {"run_id": int, "step": int, "created_at": str, "state": bytes},
        pk="run_id",
        foreign_keys=[("run_id", "runs", "id")],
    )


@migration(3, "replays: the logging teams of every K-th generation")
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


@migration(4, "the owner lease: one live coordinator per database")
def _writer_claim(db: sqlite_utils.Database) -> None:
    # At most one row (id 1): the coordinator writing this database now, and its heartbeat
    # (store/writer_claim.py). A second start or resume is refused while the claim is live.
    # (The migration's name is stored in each database, so it keeps its old words.)
    db["owner"].create(
        {"id": int, "token": str, "host": str, "pid": int, "experiment_id": str,
         "command": str, "started_at": str, "heartbeat_at": str},
        pk="id",
    )


@migration(5, "studies that decide their seeds, and their decisions")
def _study_tables(db: sqlite_utils.Database) -> None:
    # An experiment with a [decide] table: its design as JSON (coordinator/results/decisions.py
    # StudyDesign), so that resume and the results commands know its rule and rounds.
    db["studies"].create({"experiment_id": str, "design": str, "created_at": str},
                         pk="experiment_id")
    # Every round a comparison was evaluated at: its interval and state, and when.
    db["decisions"].create(
        {"id": int, "experiment_id": str, "arm": str, "baseline": str, "seeds": int,
         "mean": float, "lower": float, "upper": float, "state": str, "made_at": str},
        pk="id",
    )
    db["decisions"].create_index(["experiment_id", "arm", "baseline", "seeds"], unique=True)


def now_text() -> str:
    return (
        time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime())
        + f".{int(time.time() * 1000) % 1000:03d}Z"
    )


def open_database(path: str | Path, busy_timeout_seconds: float = 5.0) -> sqlite_utils.Database:
    """Open (creating if needed) a results database and bring its schema up to date."""
    path = Path(path)
    if not path.parent.is_dir():
        raise StorageError(
            f"cannot create {path}: the directory {path.parent} does not exist"
            if not path.parent.exists()
            else f"cannot create {path}: {path.parent} is not a directory"
        )
    try:
        connection = sqlite3.connect(str(path), timeout=busy_timeout_seconds, isolation_level=None)
        db = sqlite_utils.Database(connection)
        tables = set(db.table_names())
    except sqlite3.DatabaseError as error:
        raise health.storage_error(error, path) from None
    if tables and MIGRATIONS_TABLE not in tables:
        raise StorageError(
            f"{path} is an SQLite database of another application (tables: "
            f"{', '.join(sorted(tables)[:5])}); refusing to touch it"
        )
    try:
        _refuse_newer(db)  # before WAL mode, which would change the file
    except sqlite3.DatabaseError as error:
        raise health.storage_error(error, path) from None
    except StorageError:
        db.close()
        raise
    try:
        db.enable_wal()
        db.execute("PRAGMA synchronous=NORMAL")
        db.execute("PRAGMA foreign_keys=ON")
        _migrate(db)
    except sqlite3.OperationalError as error:
        unwritable = unwritable_or_none(error, f"cannot prepare {path}")
        if unwritable is not None:
            raise unwritable from None
        raise StorageError(f"cannot prepare {path}: {error}") from None
    except sqlite3.DatabaseError as error:
        raise health.storage_error(error, path) from None
    return db


#: how long opening a database waits for a lock to apply pending migrations
MIGRATION_WAIT_SECONDS = 10.0


def _refuse_newer(db: sqlite_utils.Database) -> None:
    """StorageError if the file has migrations this bfc does not know (a later bfc's)."""
    applied = _applied(db)
    known = {version for version, _, _ in _MIGRATIONS}
    if applied - known:
        raise StorageError(
            f"database schema version {max(applied)} is newer than this bfc ({max(known)}); "
            "upgrade bfc"
        )


def _migrate(db: sqlite_utils.Database) -> None:
    """Apply the pending migrations (a newer file was refused before: _refuse_newer)."""
    applied = _applied(db)
    known = {version for version, _, _ in _MIGRATIONS}
    if known <= applied:
        return  # nothing to write: a file in use by another process is not touched

    def apply() -> None:
        if MIGRATIONS_TABLE not in db.table_names():
            db[MIGRATIONS_TABLE].create(
                {"version": int, "name": str, "applied_at": str}, pk="version")
        done = _applied(db)  # read again under the lock: another process may have migrated
        for version, name, function in _MIGRATIONS:
            if version not in done:
                function(db)
                db[MIGRATIONS_TABLE].insert(
                    {"version": version, "name": name, "applied_at": now_text()})

    retrying(lambda: transaction(db, apply, "cannot prepare the database"),
             MIGRATION_WAIT_SECONDS)


def _applied(db: sqlite_utils.Database) -> set[int]:
    if MIGRATIONS_TABLE not in db.table_names():
        return set()
    return {row["version"] for row in db[MIGRATIONS_TABLE].rows}


def schema_version(db: sqlite_utils.Database) -> int:
    return max(row["version"] for row in db[MIGRATIONS_TABLE].rows)
