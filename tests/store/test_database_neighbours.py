"""Hostile and faulty neighbours of the results database, with real coordinator processes:
another process holding the write lock, a second coordinator, a resume killed early, failed
runs revived. Each ends with every generations row identical to an uninterrupted run's.

The process under test is the coordinator that meets the neighbour; the uninterrupted
reference and the ``resume`` that completes a database afterwards run in this process
(tests/support/processes.py: coordinator_in_process), the same command without a process
start. The tests wait for what the coordinator says (its log) or writes, not for a time."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from tests.support.processes import (
    coordinator_command,
    coordinator_in_process,
    count,
    environment,
    free_port,
    generation_rows,
    start_in_process,
    start_worker,
    wait_for,
)

pytestmark = [pytest.mark.integration, pytest.mark.slow]

#: 2 runs of 150 generations: about 1.5 s of computing here, 300 generations rows (a
#: coordinator under test stores about 100 of them at each flush)
ARGUMENTS = ("--variant", "stepwise,no_critic", "--generations", "150", "--seed", "3",
             "--evaluation-episodes", "2")
#: the coordinators under test: one rollout thread, a checkpoint every second
SERVED = ("--workers", "1", "--checkpoint-seconds", "1")
TOTAL = 300
#: a coordinator checks its bound on rows held when a flush is refused, the first time a
#: busy timeout (1 s) and up to a flush interval after the lock: by then it has computed up
#: to 300 rows more, so where the bound is to stop runs mid-run they are longer
LONG = ("--variant", "stepwise,no_critic", "--generations", "300", "--seed", "3",
        "--evaluation-episodes", "2")
LONG_TOTAL = 600
EXIT_DATABASE_UNWRITABLE = 3


def uninterrupted(db: Path, arguments: tuple[str, ...], total: int) -> list[tuple]:
    code, stderr = start_in_process(db, *arguments, "--workers", "2")
    assert code == 0, stderr
    rows = generation_rows(db)
    assert len(rows) == total
    return rows


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> list[tuple]:
    return uninterrupted(tmp_path_factory.mktemp("reference") / "reference.db", ARGUMENTS,
                         TOTAL)


class Served:
    """A coordinator process (its own process group) whose stderr goes to a file."""

    def __init__(self, db: Path, arguments: list[str]) -> None:
        self.log = db.with_name(f"{db.stem}-{len(list(db.parent.glob('*.log')))}.log")
        self.process = subprocess.Popen(arguments, env=environment(), stdin=subprocess.DEVNULL,
                                        stdout=subprocess.DEVNULL, stderr=self.log.open("w"),
                                        start_new_session=True)
        self.pid = self.process.pid

    def said(self, *texts: str, since: int = 0) -> bool:
        """Whether its stderr says these texts in this order, from offset ``since`` on."""
        log = self.log.read_text()
        at = since
        for text in texts:
            at = log.find(text, at)
            if at < 0:
                return False
        return True

    def told(self) -> int:
        """How much it has written to stderr so far (an offset for :meth:`said`)."""
        return len(self.log.read_text())

    def finish(self, timeout: float = 120) -> str:
        """Its exit (within ``timeout``) and everything it wrote to stderr."""
        try:
            self.process.wait(timeout)
        finally:
            self.kill()
        return self.log.read_text()

    def kill(self) -> None:
        if self.process.poll() is None:
            os.killpg(self.pid, signal.SIGKILL)
            self.process.wait(10)

    @property
    def returncode(self) -> int | None:
        return self.process.poll()


def start(db: Path, *extra: str, arguments: tuple[str, ...] = ARGUMENTS) -> Served:
    return Served(db, coordinator_command(db, free_port(), *arguments, *SERVED, *extra))


def resume_command(db: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "bfc.coordinator.app", "resume", "--db", str(db), "--listen",
            f"tcp/127.0.0.1:{free_port()}", "--workers", "1", "--quiet", *extra]


def resume(db: Path, *extra: str) -> tuple[int, str]:
    """``resume`` to the end, in this process: (exit code, stderr)."""
    return coordinator_in_process("resume", db, "--workers", "2", *extra)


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
    served = start(db)
    try:
        holder = lock_when(db, 100)
        locked = served.told()
        # The lock is held until the coordinator says it paused, still running.
        assert wait_for(lambda: served.said("paused: the results database is locked by "
                                            "another process", since=locked), 60), \
            served.log.read_text()
        assert served.returncode is None  # paused, not gone
        holder.rollback()
        holder.close()
        stderr = served.finish()
    finally:
        served.kill()
    assert served.returncode == 0, stderr
    assert "writable again" in stderr
    [(detail,)] = query(db, "select detail from events where kind = 'database_paused'")
    assert "kept in memory meanwhile, written now" in detail
    assert generation_rows(db) == reference
    assert query(db, "select distinct status from runs") == [("completed",)]
    assert query(db, "select count(*) from owner") == [(0,)]  # the lease is released


def test_a_lock_held_past_the_bound_stops_cleanly_and_resume_completes(tmp_path: Path) -> None:
    reference = uninterrupted(tmp_path / "reference.db", LONG, LONG_TOTAL)
    db = tmp_path / "r.db"
    served = start(db, "--max-unsaved-rows", "60", "--db-wait-seconds", "60", arguments=LONG)
    try:
        holder = lock_when(db, 1)  # from its first flush on
        locked, locked_at = served.told(), count(db, "select count(*) from generations")
        # Past the bound it stops its runs and waits for the lock to write what it holds.
        assert wait_for(lambda: served.said("stopping: ", "the bound is 60",
                                            "waiting up to 60 s for the results database",
                                            since=locked), 60), served.log.read_text()
        assert served.returncode is None
        holder.rollback()
        holder.close()
        stderr = served.finish()
    finally:
        served.kill()
    assert served.returncode == EXIT_DATABASE_UNWRITABLE, stderr
    assert "the bound is 60" in stderr and f"bfc-coordinator resume --db {db}" in stderr
    # Every row computed is stored (none lost, none left beside the database), runs are
    # interrupted and checkpointed.
    stored = generation_rows(db)
    assert locked_at + 60 <= len(stored) < LONG_TOTAL
    assert not Path(f"{db}.unsaved").exists()
    assert set(stored) <= set(reference)
    assert query(db, "select status from runs where status != 'completed'") != []
    assert query(db, "select distinct status from runs where status != 'completed'") == [
        ("interrupted",)]
    assert query(db, "select count(*) from events where kind = 'stopped_unwritable'") == [(1,)]
    assert query(db, "select count(*) from owner") == [(0,)]
    code, stderr = resume(db)
    assert code == 0, stderr
    assert generation_rows(db) == reference


def test_a_lock_at_the_end_longer_than_the_wait_keeps_the_rows_beside_the_database(
        tmp_path: Path, reference: list[tuple]) -> None:
    db = tmp_path / "r.db"
    served = start(db, "--db-wait-seconds", "1")
    try:
        holder = lock_when(db, TOTAL - 200)
        stderr = served.finish(timeout=60)  # the lock is held all along
        holder.rollback()
        holder.close()
    finally:
        served.kill()
    assert served.returncode == EXIT_DATABASE_UNWRITABLE, stderr
    kept = Path(f"{db}.unsaved")
    assert f"kept in {kept}" in stderr and f"bfc-coordinator resume --db {db}" in stderr
    assert kept.exists() and len(generation_rows(db)) < TOTAL
    code, stderr = resume(db)
    assert code == 0, stderr
    assert "generation row(s) kept in" in stderr and not kept.exists()
    assert generation_rows(db) == reference
    assert query(db, "select distinct status from runs") == [("completed",)]


def test_a_second_coordinator_is_refused_and_a_stale_lease_is_taken_over(
        tmp_path: Path, reference: list[tuple]) -> None:
    db, port = tmp_path / "r.db", free_port()
    # It rolls out nothing itself: its runs wait for a worker, so it serves all along.
    first = Served(db, coordinator_command(db, port, *ARGUMENTS, "--workers", "0"))
    worker = None
    try:
        # Its runs exist (created before the kernels load): it serves the database from now.
        assert wait_for(lambda: count(db, "select count(*) from runs") == 2, 120, 0.02)
        seconds = [subprocess.Popen(command, stdout=subprocess.DEVNULL,
                                    stderr=subprocess.PIPE, text=True, env=environment(),
                                    stdin=subprocess.DEVNULL)
                   for command in (resume_command(db), coordinator_command(
                       db, free_port(), *ARGUMENTS, *SERVED))]
        for second in seconds:
            stderr = second.communicate(timeout=60)[1]
            assert second.returncode == 2, stderr
            [line] = stderr.strip().splitlines()
            assert f"is served by another coordinator (host {os.uname().nodename}, pid " \
                   f"{first.pid}, experiment e" in line and "s ago)" in line, line
        assert first.returncode is None
        # Nothing of theirs in the database.
        assert query(db, "select count(*) from experiments") == [(1,)]
        assert query(db, "select id from runs") == [(1,), (2,)]
        assert query(db, "select count(*) from events where kind = 'resumed'") == [(0,)]
        assert query(db, "select pid from owner") == [(first.pid,)]
        worker = start_worker(port, log=tmp_path / "worker.log")
        stderr = first.finish()
    finally:
        first.kill()
        if worker is not None and worker.poll() is None:
            worker.kill()
    assert first.returncode == 0, stderr
    assert generation_rows(db) == reference

    # A lease left by a coordinator on another host that stopped beating 10 minutes ago.
    with sqlite3.connect(db) as connection:
        connection.execute(
            "insert into owner values (1, 'x', 'elsewhere.example', 4242, 'eold', 'start', "
            "'2000-01-01T00:00:00.000Z', strftime('%Y-%m-%dT%H:%M:%fZ', 'now', '-600 seconds'))")
    code, stderr = resume(db)
    assert code == 0, stderr
    assert "taking over" in stderr and "elsewhere.example" in stderr
    assert "nothing to resume" in stderr
    assert query(db, "select count(*) from owner") == [(0,)]


def test_a_resume_killed_early_loses_no_row_and_the_next_resume_completes(
        tmp_path: Path, reference: list[tuple]) -> None:
    db = tmp_path / "r.db"
    served = start(db)
    try:
        # Killed mid-run, once a running run is checkpointed (no_critic's run may be over).
        assert wait_for(lambda: count(db, "select count(*) from checkpoints c join runs r on "
                                          "r.id = c.run_id where r.status = 'running'") >= 1
                        and count(db, "select count(*) from generations") >= 100, 120, 0.02)
    finally:
        served.kill()
    first = set(generation_rows(db))
    assert 100 <= len(first) < TOTAL
    early = Served(db, resume_command(db))
    try:
        # Killed as soon as it has taken the lease over, before it computes anything.
        assert wait_for(lambda: query(db, "select pid from owner") == [(early.pid,)], 60,
                        0.02), early.log.read_text()
    finally:
        early.kill()
    second = set(generation_rows(db))
    assert first <= second <= set(reference)
    code, stderr = resume(db)
    assert code == 0, stderr
    assert "taking over" in stderr and "is not running" in stderr
    assert f"pid {early.pid}," in stderr  # the lease it left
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
    plain = subprocess.run(resume_command(db), capture_output=True, text=True, timeout=120,
                           env=environment(), stdin=subprocess.DEVNULL)
    assert plain.returncode == 0 and "1 failed: --retry-failed" in plain.stderr
    code, stderr = resume(db, "--retry-failed")
    assert code == 0, stderr
    assert query(db, "select status from runs order by id") == [("completed",), ("completed",)]
    assert query(db, "select run_id from events where kind = 'retried'") == [(1,)]
    assert generation_rows(db) == generation_rows(reference)
    evaluations = "select run_id, episodes, mean_return, sd_return from evaluations order by 1"
    assert query(db, evaluations) == query(reference, evaluations)
