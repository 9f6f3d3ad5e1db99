"""A database that refuses writes (locked, full) or is served by another coordinator: the
store waits, pauses, keeps its rows and says so (real SQLite files, no processes; the
processes are in test_database_neighbours.py). What is checked is what happens in which
order (a lock freed by another thread, a clock of the test's), never how long it took."""

from __future__ import annotations

import logging
import os
import sqlite3
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from bfc.coordinator.run_records import GenerationRecord, RunConfig
from bfc.coordinator.store import unsaved
from bfc.coordinator.store.results_store import ResultsStore, open_database
from bfc.coordinator.store.write_retry import (
    Backoff,
    DatabaseFullError,
    DatabaseLockedError,
    WritePause,
    retrying,
)
from bfc.coordinator.store.writer_claim import (
    WriterClaim,
    WriterClaimLostError,
    WriterClaimRefusedError,
    current_holder,
)


def record(generation: int) -> GenerationRecord:
    return GenerationRecord(generation, 1.0 + generation, 0.5, 0.1, 0.2, 0.3, 0.4, None, None,
                            0.001)


def new_store(path: Path, busy_timeout: float = 0.1, **bounds) -> tuple[ResultsStore, int]:
    store = ResultsStore(open_database(path, busy_timeout_seconds=busy_timeout), "etest",
                         **bounds)
    store.create_experiment("test", "0", "host")
    [run_id] = store.create_runs([(RunConfig("no_critic", 1, 0, 10), "published")], "0")
    return store, run_id


def hold_lock(path: Path) -> sqlite3.Connection:
    """Another process's connection holding the write lock (as `BEGIN IMMEDIATE` does)."""
    other = sqlite3.connect(path, isolation_level=None, check_same_thread=False)
    other.execute("begin immediate")
    return other


def stored(path: Path, sql: str) -> list[tuple]:
    with sqlite3.connect(path) as connection:
        return connection.execute(sql).fetchall()


def test_a_deferred_transaction_fails_at_once_where_begin_immediate_waits(tmp_path) -> None:
    """Why every write is BEGIN IMMEDIATE: a transaction that reads before it writes cannot
    wait for the lock (SQLite answers busy at once); IMMEDIATE waits the busy timeout. The
    busy timeout is long, and the lock is freed by another thread while a write waits: the
    deferred transaction has failed before that, the flush gets in after it."""
    path = tmp_path / "r.db"
    store, run_id = new_store(path, busy_timeout=30.0)
    other = hold_lock(path)
    released = threading.Event()

    def release() -> None:
        other.rollback()
        released.set()

    late = threading.Timer(10.0, release)  # what a deferred transaction that waited would get
    late.start()
    try:
        with pytest.raises(sqlite3.OperationalError, match="locked"):
            with store.db.atomic():  # what the store did before
                store.db.execute("select count(*) from generations").fetchone()
                store.db.execute("update runs set generations_done = 1")
        assert not released.is_set()  # it failed while the lock was held: it did not wait
    finally:
        late.cancel()

    began = threading.Event()
    order: list[str] = []

    def traced(statement: str) -> None:
        if statement.upper().startswith("BEGIN IMMEDIATE"):
            order.append("begin")
            began.set()

    def release_once_it_began() -> None:
        assert began.wait(30)
        time.sleep(0.2)  # into SQLite's busy wait
        order.append("released")
        release()

    store.db.conn.set_trace_callback(traced)
    releaser = threading.Thread(target=release_once_it_began)
    releaser.start()
    store.add_generation(run_id, record(0), 1)
    store.flush()  # waits for the lock instead of failing
    releaser.join(30)
    store.db.conn.set_trace_callback(None)
    assert order == ["begin", "released"]  # it began while locked, and got in once freed
    assert stored(path, "select count(*) from generations") == [(1,)]
    other.close()


def test_a_locked_flush_pauses_keeps_its_rows_and_resumes_when_free(tmp_path: Path) -> None:
    path = tmp_path / "r.db"
    store, run_id = new_store(path)
    store.pause = WritePause(clock=lambda: 0.0)  # the next patient try never comes due here
    other = hold_lock(path)
    store.add_generation(run_id, record(0), 1)
    with pytest.raises(DatabaseLockedError):
        store.flush()  # a patient try: it waits the busy timeout, then pauses
    assert store.pause.active and store.unsaved_rows() == 1
    assert store.paused_text().startswith("paused: database locked")
    store.add_generation(run_id, record(1), 2)
    # A try that waited a busy timeout (now a long one) would outlast the lock and get in.
    store.db.execute("pragma busy_timeout = 30000")
    freed = threading.Event()
    late = threading.Timer(10.0, lambda: (other.rollback(), freed.set()))
    late.start()
    try:
        with pytest.raises(DatabaseLockedError):
            store.flush()  # before the next patient try: does not wait the busy timeout
        assert not freed.is_set()  # refused while the lock was held
    finally:
        late.cancel()
    other.rollback()
    store.flush()  # the lock is free: the next flush gets in at once
    assert not store.pause.active and store.paused_text() is None
    assert stored(path, "select generation from generations order by generation") == [(0,), (1,)]
    [(kind, detail)] = stored(path, "select kind, detail from events")
    assert kind == "database_paused" and "2 row(s) kept in memory" in detail
    other.close()


def test_a_full_database_pauses_until_there_is_room(tmp_path: Path) -> None:
    path = tmp_path / "r.db"
    store, run_id = new_store(path)
    pages = store.db.execute("pragma page_count").fetchone()[0]
    store.db.execute(f"pragma max_page_count = {pages + 1}")  # "database or disk is full"
    team = np.zeros((4, 80, 5), np.float32)
    for generation in range(30):
        store.add_generation(run_id, record(generation), generation + 1)
        store.add_logging_team(run_id, generation, team, team[..., :4], generation)
    with pytest.raises(DatabaseFullError):
        store.flush()
    assert store.paused_text().startswith("paused: database full")
    with pytest.raises(DatabaseFullError):
        store.flush()  # not due yet: not tried (a try would write everything again)
    assert store.unsaved_rows() == 60
    store.db.execute("pragma max_page_count = 1000000")
    store.pause._next_try = 0.0  # the backoff has passed
    store.flush()
    assert stored(path, "select count(*) from generations") == [(30,)]
    assert stored(path, "select count(*) from logging_teams") == [(30,)]


def test_past_the_bound_the_store_says_stop(tmp_path: Path) -> None:
    path = tmp_path / "r.db"
    store, run_id = new_store(path, max_unsaved_rows=3)
    other = hold_lock(path)
    for generation in range(2):
        store.add_generation(run_id, record(generation), generation + 1)
    with pytest.raises(DatabaseLockedError):
        store.flush()
    assert not store.must_stop()
    store.add_generation(run_id, record(2), 3)
    assert store.must_stop() and "the bound is 3" in store.stop_reason
    other.rollback()
    store.flush()
    assert store.must_stop()  # the stop stays decided once the rows are written
    other.close()


def test_rows_computed_twice_while_the_writes_wait_are_written_once(tmp_path: Path) -> None:
    """A run taken up again during a pause (a joined process lost) starts from the newest
    checkpoint, the buffered one, and rows it computes again are checked, not duplicated."""
    path = tmp_path / "r.db"
    store, run_id = new_store(path)
    other = hold_lock(path)
    for generation in range(3):
        store.add_generation(run_id, record(generation), generation + 1)
    store.add_checkpoint(run_id, 3, b"newer")
    with pytest.raises(DatabaseLockedError):
        store.flush()
    assert store.run_config_and_checkpoint(run_id)[1] == b"newer"
    for generation in range(3):
        store.add_generation(run_id, record(generation), generation + 1)
    other.rollback()
    store.flush()
    assert stored(path, "select count(*) from generations") == [(3,)]
    assert (store.verified_rows, store.mismatched_rows) == (3, 0)
    other.close()


def test_flush_waiting_waits_with_backoff_then_gives_up(tmp_path: Path, monkeypatch) -> None:
    """flush_waiting tries again after growing pauses until its wait is over, then raises,
    keeping the rows; a lock freed during a pause lets the next try in. The pauses are
    counted on the test's clock instead of slept (each try still waits the busy timeout)."""
    from bfc.coordinator.store import results_store, write_retry

    path = tmp_path / "r.db"
    store, run_id = new_store(path)
    other = hold_lock(path)
    now = [0.0]
    pauses: list[float] = []
    during_a_pause = []  # what happens while flush_waiting pauses

    def sleep(seconds: float) -> None:
        pauses.append(seconds)
        now[0] += seconds
        while during_a_pause:
            during_a_pause.pop()()

    def retrying(attempt, wait_seconds, on_refused=None):
        return write_retry.retrying(attempt, wait_seconds, on_refused, sleep=sleep,
                                    clock=lambda: now[0])

    monkeypatch.setattr(results_store, "retrying", retrying)
    store.add_generation(run_id, record(0), 1)
    with pytest.raises(DatabaseLockedError):
        store.flush_waiting(0.6)
    assert pauses == [0.25, 0.35]  # three tries, the last when the wait is over
    assert store.unsaved_rows() == 1
    pauses.clear()
    during_a_pause.append(other.rollback)
    store.flush_waiting(10.0)
    assert pauses == [0.25]  # refused once, then in
    assert stored(path, "select count(*) from generations") == [(1,)]
    other.close()


def test_backoff_doubles_to_its_longest_and_retrying_stops_at_its_wait() -> None:
    backoff = Backoff(0.25, 8.0)
    assert [backoff.next() for _ in range(7)] == [0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 8.0]
    now = [0.0]
    pauses: list[float] = []

    def sleep(seconds: float) -> None:
        pauses.append(seconds)
        now[0] += seconds

    def refuse() -> None:
        raise DatabaseLockedError("locked")

    with pytest.raises(DatabaseLockedError):
        retrying(refuse, 3.0, sleep=sleep, clock=lambda: now[0])
    assert pauses == [0.25, 0.5, 1.0, 1.25]  # the last pause ends at the wait
    tries = iter([DatabaseFullError("full"), None])

    def second_time_lucky() -> str:
        error = next(tries)
        if error is not None:
            raise error
        return "written"

    assert retrying(second_time_lucky, 3.0, sleep=sleep, clock=lambda: now[0]) == "written"


def test_unsaved_rows_go_beside_the_database_and_come_back(tmp_path: Path) -> None:
    path = tmp_path / "r.db"
    store, run_id = new_store(path)
    team = np.ones((4, 80, 5), np.float32)
    for generation in range(3):
        store.add_generation(run_id, record(generation), generation + 1)
    store.add_logging_team(run_id, 2, team, team[..., :4], 2**63 + 5)
    store.add_checkpoint(run_id, 3, b"\x00state")
    store.set_status(run_id, "interrupted")
    store.add_event("test", "kept")
    saved = unsaved.save(store, path, "locked by another process")
    assert saved == unsaved.unsaved_path(path) and saved.exists()

    fresh = ResultsStore(store.db, "eother")
    assert unsaved.write_back(fresh, path).startswith("wrote the 3 generation row(s)")
    assert not saved.exists()
    assert stored(path, "select generation, score from generations order by generation") == [
        (0, 1.0), (1, 2.0), (2, 3.0)]
    assert stored(path, "select status, generations_done from runs") == [("interrupted", 3)]
    assert stored(path, "select step, state from checkpoints") == [(3, b"\x00state")]
    assert stored(path, "select seed, move_policies from logging_teams") == [
        (str(2**63 + 5), team.tobytes())]
    assert stored(path, "select kind from events") == [("test",)]
    assert unsaved.write_back(fresh, path) is None


def test_a_rewind_waiting_in_memory_travels_with_the_unsaved_rows(tmp_path: Path) -> None:
    """A run rewound past a quarantined worker while the database is locked: the deletion of
    its stored rows is kept with the rows computed again, and applied first."""
    path = tmp_path / "r.db"
    store, run_id = new_store(path)
    for generation in range(6):
        store.add_generation(run_id, record(generation), generation + 1)
    store.flush()
    other = hold_lock(path)
    store.rewind(run_id, 3, (3, b"state at step 3"))
    again = GenerationRecord(3, -1.0, 0.5, 0.1, 0.2, 0.3, 0.4, None, None, 0.001)
    store.add_generation(run_id, again, 4)
    with pytest.raises(DatabaseLockedError):
        store.flush()
    unsaved.save(store, path, "locked by another process")
    other.rollback()
    other.close()
    fresh = ResultsStore(store.db, "eother")
    unsaved.write_back(fresh, path)
    assert stored(path, "select generation, score from generations order by generation") == [
        (0, 1.0), (1, 2.0), (2, 3.0), (3, -1.0)]
    assert stored(path, "select step, state from checkpoints") == [(3, b"state at step 3")]
    assert stored(path, "select status, generations_done from runs") == [("running", 4)]
    assert fresh.mismatched_rows == 0


def test_the_writer_claim_refuses_a_live_holder_and_takes_a_stale_one_over(tmp_path) -> None:
    path = tmp_path / "r.db"
    db = open_database(path, busy_timeout_seconds=0.5)
    first = WriterClaim(path, "efirst", "test")
    assert first.acquire(db, 1.0) is None
    holder = current_holder(db)
    assert (holder.pid, holder.experiment_id, holder.token) == (os.getpid(), "efirst",
                                                               first.token)
    # Another host with a fresh heartbeat: live.
    db.execute("update owner set host = 'elsewhere.example'")
    second = WriterClaim(path, "esecond", "test")
    with pytest.raises(WriterClaimRefusedError, match=r"host elsewhere\.example, pid \d+, "
                       r"experiment efirst, heartbeat \d+ s ago"):
        second.acquire(db, 1.0)
    assert current_holder(db).token == first.token  # nothing written
    # ... whose heartbeat stopped 10 minutes ago: stale, taken over.
    db.execute("update owner set heartbeat_at = '2000-01-01T00:00:00.000Z'")
    note = second.acquire(db, 1.0)
    assert "taking over" in note and "heartbeat" in note and "s old" in note
    assert current_holder(db).token == second.token
    # The old holder's store can no longer write (every transaction checks the claim).
    store = ResultsStore(db, "efirst")
    store.writer_claim = first
    store.add_event("late", "after the takeover")
    with pytest.raises(WriterClaimLostError):
        store.flush()
    assert stored(path, "select count(*) from events") == [(0,)]
    # The same host and a pid that is not running: stale.
    db.execute("update owner set host = ?, pid = ?", [second.host, 2**22 + 12345])
    third = WriterClaim(path, "ethird", "test")
    assert "is not running" in third.acquire(db, 1.0)
    assert third.release(db) and current_holder(db) is None
    first.release(db)
    second.release(db)


def test_the_progress_display_shows_a_paused_line(capsys: pytest.CaptureFixture) -> None:
    from bfc.coordinator.app.progress import ProgressDisplay
    from bfc.coordinator.service.status import ProgressSnapshot as Progress

    state = {"paused": None}
    display = ProgressDisplay([1], 10, 0, True, "etest", "tcp/127.0.0.1:1", Path("r.db"),
                              paused=lambda: state["paused"])
    with display:
        display.update(Progress({1: 2}, {1: 10}, {}, 0, 0))
        state["paused"] = "paused: database locked for 3 s, 40 row(s) kept in memory"
        display.update(Progress({1: 3}, {1: 10}, {}, 0, 0))
    assert "paused: database locked for 3 s" in capsys.readouterr().err


def test_the_heartbeat_skips_a_beat_under_a_lock_and_notices_a_take_over(
        tmp_path, monkeypatch) -> None:
    """The holder's heartbeat thread: a beat that meets another connection's write lock is
    skipped (the claim stays), the next one lands, and one that finds another token stops
    the thread and marks the claim lost."""
    from bfc.coordinator.store import writer_claim

    monkeypatch.setattr(writer_claim, "HEARTBEAT_SECONDS", 0.05)
    path = tmp_path / "r.db"
    db = open_database(path, busy_timeout_seconds=0.5)
    db.execute("pragma busy_timeout = 50")
    claim = WriterClaim(path, "ebeat", "test")
    assert claim.acquire(db, 1.0) is None
    db.execute("update owner set heartbeat_at = 'before the lock'")
    other = hold_lock(path)
    skipped = threading.Event()

    class Watch(logging.Handler):
        def emit(self, entry: logging.LogRecord) -> None:
            if "heartbeat skipped" in entry.getMessage():
                skipped.set()

    logger = logging.getLogger("bfc")
    watch, level = Watch(), logger.level
    logger.addHandler(watch)
    logger.setLevel(logging.DEBUG)
    try:
        assert skipped.wait(10)  # a beat met the lock
        assert stored(path, "select heartbeat_at from owner") == [("before the lock",)]
        other.execute("rollback")
        assert wait_until(lambda: stored(path, "select heartbeat_at from owner")
                          != [("before the lock",)])
        assert not claim.lost
        with sqlite3.connect(path) as connection:  # another process takes the claim over
            connection.execute("update owner set token = 'someone else'")
        assert wait_until(lambda: claim.lost)
        claim._thread.join(5)
        assert not claim._thread.is_alive()
    finally:
        logger.removeHandler(watch)
        logger.setLevel(level)
        other.close()


def wait_until(predicate, seconds: float = 10.0) -> bool:
    until = time.monotonic() + seconds
    while time.monotonic() < until:
        if predicate():
            return True
        time.sleep(0.01)
    return False
