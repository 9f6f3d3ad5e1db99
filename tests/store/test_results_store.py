"""The results store: schema, buffering, and refusing what is not ours."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from bfc.common.errors import StorageError
from bfc.coordinator.run_records import GenerationRecord, RunConfig
from bfc.coordinator.store.results_store import (
    DatabaseLockedError,
    ResultsStore,
    open_database,
    schema_version,
)


def record(generation: int, score: float = 1.0) -> GenerationRecord:
    return GenerationRecord(generation, score, 0.5, 0.1, 0.2, 0.3, 0.4, None, None, 0.001)


def store_with_run(path: Path) -> tuple[ResultsStore, int]:
    db = open_database(path, busy_timeout_seconds=0.1)
    store = ResultsStore(db, "etest")
    store.create_experiment("test", "0", "host")
    [run_id] = store.create_runs([(RunConfig("no_critic", 1, 0, 10), "published")], "0")
    return store, run_id


def test_new_database_has_the_schema_and_is_wal(tmp_path: Path) -> None:
    db = open_database(tmp_path / "r.db")
    assert {"runs", "generations", "checkpoints", "evaluations", "events", "experiments"} <= set(
        db.table_names()
    )
    assert schema_version(db) == 5
    assert db.execute("pragma journal_mode").fetchone()[0] == "wal"
    db.close()
    assert schema_version(open_database(tmp_path / "r.db")) == 5  # reopening migrates nothing


def test_buffered_rows_land_in_one_flush(tmp_path: Path) -> None:
    store, run_id = store_with_run(tmp_path / "r.db")
    for generation in range(5):
        store.add_generation(run_id, record(generation), generation + 1)
    assert store.db["generations"].count == 0
    store.flush()
    assert store.db["generations"].count == 5
    assert store.db["runs"].get(run_id)["generations_done"] == 5


def test_a_locked_database_keeps_the_buffer_until_it_is_free(tmp_path: Path) -> None:
    path = tmp_path / "r.db"
    store, run_id = store_with_run(path)
    store.add_generation(run_id, record(0), 1)
    other = sqlite3.connect(path, isolation_level=None)
    other.execute("begin exclusive")
    with pytest.raises(DatabaseLockedError):
        store.flush()
    assert store.pending() > 0
    other.execute("rollback")
    other.close()
    store.flush()
    assert store.pending() == 0
    assert store.db["generations"].count == 1


def test_a_file_that_is_not_sqlite_is_refused_untouched(tmp_path: Path) -> None:
    path = tmp_path / "r.db"
    path.write_bytes(b"not a database at all" * 100)
    before = path.read_bytes()
    with pytest.raises(StorageError, match="not an SQLite database"):
        open_database(path)
    assert path.read_bytes() == before


def test_another_applications_database_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "r.db"
    connection = sqlite3.connect(path)
    connection.execute("create table invoices (id integer primary key)")
    connection.commit()
    connection.close()
    with pytest.raises(StorageError, match="another application"):
        open_database(path)


def test_a_newer_schema_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "r.db"
    open_database(path).execute("insert into bfc_migrations values (999, 'future', 'x')")
    with pytest.raises(StorageError, match="newer"):
        open_database(path)


def test_a_flush_writes_each_buffered_row_once(tmp_path: Path) -> None:
    """A flush empties every buffer: a logging team is written once, not again at every later
    flush (which once made a 1,100-run sweep slow down flush after flush)."""
    import numpy as np

    from bfc.coordinator.run_records import RunConfig
    from bfc.coordinator.store.results_store import ResultsStore

    db = open_database(tmp_path / "r.db")
    store = ResultsStore(db, "etest")
    store.create_experiment("t", "0", "h")
    [run_id] = store.create_runs([(RunConfig("stepwise", 0, 0, 10), "published")], "0")
    store.add_logging_team(run_id, 0, np.zeros((4, 80, 5), np.float32),
                           np.zeros((4, 80, 4), np.float32), 7)
    store.flush()
    db.execute("delete from logging_teams")
    store.flush()
    assert db.execute("select count(*) from logging_teams").fetchone()[0] == 0
    assert store.pending() == 0


def test_a_rewind_not_yet_flushed_replaces_the_stored_checkpoint(tmp_path: Path) -> None:
    """A run leased right after a rewind (a quarantined member's, before the next flush)
    starts from the rewind's checkpoint, not from the stored one the rewind deletes."""
    store, run_id = store_with_run(tmp_path / "r.db")
    store.add_checkpoint(run_id, 61, b"the member's checkpoint")
    store.flush()
    assert store.run_config_and_checkpoint(run_id)[1] == b"the member's checkpoint"
    store.rewind(run_id, 0, None)
    assert store.run_config_and_checkpoint(run_id)[1] is None
    store.rewind(run_id, 5, (6, b"a later point"))
    assert store.run_config_and_checkpoint(run_id)[1] is None  # the earlier rewind wins
    store.flush()
    assert store.run_config_and_checkpoint(run_id)[1] is None
