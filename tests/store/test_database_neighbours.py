"""Hostile and faulty neighbours of the results database, with real coordinator processes:
another process holding the write lock, a second coordinator, a resume killed early, failed
runs revived. Each ends with every generations row identical to an uninterrupted run's."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.support.processes import (
    coordinator_command,
    count,
    environment,
    free_port,
    generation_rows,
    run_coordinator,
    wait_for,
)

pytestmark = pytest.mark.integration

#: 2 runs of 400 generations: about 4 s of computing here, 800 generations rows
ARGUMENTS = ("--variant", "stepwise,no_critic", "--generations", "400", "--seed", "3",
             "--evaluation-episodes", "2", "--workers", "1", "--checkpoint-seconds", "1")
TOTAL = 800
EXIT_DATABASE_UNWRITABLE = 3


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> list[tuple]:
    db = tmp_path_factory.mktemp("reference") / "reference.db"
    done = run_coordinator(db, *ARGUMENTS)
    assert done.returncode == 0, done.stderr
    rows = generation_rows(db)
    assert len(rows) == TOTAL
    return rows


def start(db: Path, *extra: str, command: str = "start") -> subprocess.Popen:
    arguments = coordinator_command(db, free_port(), *ARGUMENTS, *extra)
    if command == "resume":  # resume takes no run options
        arguments = resume_command(db, *extra)
    return subprocess.Popen(arguments, env=environment(), stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)


def resume_command(db: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "bfc.coordinator.cli", "resume", "--db", str(db), "--listen",
            f"tcp/127.0.0.1:{free_port()}", "--workers", "1", "--quiet", *extra]


def resume(db: Path, *extra: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(resume_command(db, *extra), capture_output=True, text=True,
                          timeout=timeout, env=environment(), stdin=subprocess.DEVNULL)


def finish(process: subprocess.Popen, timeout: float = 120) -> str:
    try:
        return process.communicate(timeout=timeout)[1]
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)


def query(db: Path, sql: str) -> list[tuple]:
    with sqlite3.connect(db, timeout=10) as connection:
        return connection.execute(sql).fetchall()


def lock_when(db: Path, rows: int) -> sqlite3.Connection:
    """Take the write lock, as another program would, once ``rows`` generations are stored."""
    assert wait_for(lambda: count(db, "select count(*) from generations") >= rows, 120, 0.02)
    holder = sqlite3.connect(db, timeout=10, isolation_level=None)
    holder.execute("begin immediate")
    return holder


def test_a_lock_held_mid_run_pauses_the_writes_and_the_rows_come_out_identical(
        tmp_path: Path, reference: list[tuple]) -> None:
    db = tmp_path / "r.db"
    process = start(db)
    holder = lock_when(db, 250)
    time.sleep(3.0)
    assert process.poll() is None  # paused, not gone
    holder.rollback()
    holder.close()
    stderr = finish(process)
    assert process.returncode == 0, stderr
    assert "paused: the results database is locked by another process" in stderr
    assert "writable again" in stderr
    [(detail,)] = query(db, "select detail from events where kind = 'database_paused'")
    assert "kept in memory meanwhile, written now" in detail
    assert generation_rows(db) == reference
    assert query(db, "select distinct status from runs") == [("completed",)]
    assert query(db, "select count(*) from owner") == [(0,)]  # the lease is released


def test_a_lock_held_past_the_bound_stops_cleanly_and_resume_completes(
        tmp_path: Path, reference: list[tuple]) -> None:
    db = tmp_path / "r.db"
    process = start(db, "--max-unsaved-rows", "60", "--db-wait-seconds", "60")
    holder = lock_when(db, 250)
    locked_at = count(db, "select count(*) from generations")
    assert wait_for(lambda: process.poll() is not None, 6.0) is False  # waits for the lock
    holder.rollback()
    holder.close()
    stderr = finish(process)
    assert process.returncode == EXIT_DATABASE_UNWRITABLE, stderr
    assert "the bound is 60" in stderr and f"bfc-coordinator resume --db {db}" in stderr
    # Every row computed is stored (none lost), runs are interrupted and checkpointed.
    stored = generation_rows(db)
    assert locked_at + 60 <= len(stored) < TOTAL
    assert set(stored) <= set(reference)
    assert query(db, "select status from runs where status != 'completed'") != []
    assert query(db, "select distinct status from runs where status != 'completed'") == [
        ("interrupted",)]
    assert query(db, "select count(*) from events where kind = 'stopped_unwritable'") == [(1,)]
    assert query(db, "select count(*) from owner") == [(0,)]
    done = resume(db)
    assert done.returncode == 0, done.stderr
    assert generation_rows(db) == reference


def test_a_lock_at_the_end_longer_than_the_wait_keeps_the_rows_beside_the_database(
        tmp_path: Path, reference: list[tuple]) -> None:
    db = tmp_path / "r.db"
    process = start(db, "--db-wait-seconds", "2")
    holder = lock_when(db, TOTAL - 250)
    stderr = finish(process, timeout=60)  # the lock is held all along
    holder.rollback()
    holder.close()
    assert process.returncode == EXIT_DATABASE_UNWRITABLE, stderr
    kept = Path(f"{db}.unsaved")
    assert f"kept in {kept}" in stderr and f"bfc-coordinator resume --db {db}" in stderr
    assert kept.exists() and len(generation_rows(db)) < TOTAL
    done = resume(db)
    assert done.returncode == 0, done.stderr
    assert "generation row(s) kept in" in done.stderr and not kept.exists()
    assert generation_rows(db) == reference
    assert query(db, "select distinct status from runs") == [("completed",)]


def test_a_second_coordinator_is_refused_and_a_stale_lease_is_taken_over(
        tmp_path: Path, reference: list[tuple]) -> None:
    db = tmp_path / "r.db"
    first = start(db)
    # Its runs exist (created before the kernels load): it serves the database from now on.
    assert wait_for(lambda: count(db, "select count(*) from runs") == 2, 120, 0.02)
    seconds = [subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                text=True, env=environment(), stdin=subprocess.DEVNULL)
               for command in (resume_command(db), coordinator_command(db, free_port(),
                                                                       *ARGUMENTS))]
    for second in seconds:
        stderr = second.communicate(timeout=60)[1]
        assert second.returncode == 2, stderr
        [line] = stderr.strip().splitlines()
        assert f"is served by another coordinator (host {os.uname().nodename}, pid " \
               f"{first.pid}, experiment e" in line and "s ago)" in line, line
    assert first.poll() is None
    # Nothing of theirs in the database.
    assert query(db, "select count(*) from experiments") == [(1,)]
    assert query(db, "select id from runs") == [(1,), (2,)]
    assert query(db, "select count(*) from events where kind = 'resumed'") == [(0,)]
    assert query(db, "select pid from owner") == [(first.pid,)]
    stderr = finish(first)
    assert first.returncode == 0, stderr
    assert generation_rows(db) == reference

    # A lease left by a coordinator on another host that stopped beating 10 minutes ago.
    with sqlite3.connect(db) as connection:
        connection.execute(
            "insert into owner values (1, 'x', 'elsewhere.example', 4242, 'eold', 'start', "
            "'2000-01-01T00:00:00.000Z', strftime('%Y-%m-%dT%H:%M:%fZ', 'now', '-600 seconds'))")
    done = resume(db)
    assert done.returncode == 0, done.stderr
    assert "taking over" in done.stderr and "elsewhere.example" in done.stderr
    assert "nothing to resume" in done.stderr
    assert query(db, "select count(*) from owner") == [(0,)]


def test_a_resume_killed_early_loses_no_row_and_the_next_resume_completes(
        tmp_path: Path, reference: list[tuple]) -> None:
    db = tmp_path / "r.db"
    process = start(db)
    assert wait_for(lambda: count(db, "select count(*) from checkpoints") >= 2
                    and count(db, "select count(*) from generations") >= 250, 120, 0.02)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait(10)
    first = set(generation_rows(db))
    assert 250 <= len(first) < TOTAL
    early = start(db, command="resume")
    time.sleep(1.5)
    os.killpg(early.pid, signal.SIGKILL)
    early.wait(10)
    second = set(generation_rows(db))
    assert first <= second <= set(reference)
    done = resume(db)
    assert done.returncode == 0, done.stderr
    assert "taking over" in done.stderr and "is not running" in done.stderr
    assert generation_rows(db) == reference
    assert query(db, "select count(*) from events where kind = 'row_mismatch'") == [(0,)]


def test_resume_retry_failed_continues_a_failed_run(tmp_path: Path) -> None:
    from tests.workers.test_failing_rollouts import _serve

    reference = tmp_path / "reference.db"
    assert _serve(reference, lambda batch: None)

    def stepwise_fails_at_step_2(batch) -> None:
        if batch.batch_id == "1:2":
            raise RuntimeError("injected: a worker that keeps crashing on this batch")

    db = tmp_path / "failed.db"
    _serve(db, stepwise_fails_at_step_2)
    assert query(db, "select id, status from runs order by id") == [(1, "failed"),
                                                                  (2, "completed")]
    plain = resume(db)
    assert plain.returncode == 0 and "1 failed: --retry-failed" in plain.stderr
    done = resume(db, "--retry-failed")
    assert done.returncode == 0, done.stderr
    assert query(db, "select status from runs order by id") == [("completed",), ("completed",)]
    assert query(db, "select run_id from events where kind = 'retried'") == [(1,)]
    assert generation_rows(db) == generation_rows(reference)
    evaluations = "select run_id, episodes, mean_return, sd_return from evaluations order by 1"
    assert query(db, evaluations) == query(reference, evaluations)
