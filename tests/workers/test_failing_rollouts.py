"""A local rollout that fails is tried again and changes nothing; one that always fails fails
its run, clearly, and the others go on (an in-process coordinator, real Zenoh, real SQLite)."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest
import zenoh

from bfc.coordinator.run_records import RunConfig
from bfc.coordinator.service import applying
from bfc.coordinator.service import rollout_threads as local_rollout
from bfc.coordinator.service.loop import Coordinator, ServiceSettings
from bfc.coordinator.service.run_lending import LendingSource, RunLending
from bfc.coordinator.service.zenoh_edge import coordinator_config
from bfc.coordinator.store.results_store import ResultsStore, open_database
from tests.support.processes import free_port, generation_rows

CONFIGS = [RunConfig("stepwise", seed=4, sensing=0, generations=6, evaluation_episodes=3),
           RunConfig("no_critic", seed=9, sensing=0, generations=6, evaluation_episodes=3)]


def _serve(db_path: Path, fail, local_threads: int = 2) -> bool:
    """Serve CONFIGS with local threads whose rollout calls ``fail(batch)`` first."""
    real = local_rollout.roll_out

    def flaky(batch, split=None):
        fail(batch)
        return real(batch, split)

    patch = pytest.MonkeyPatch()
    patch.setattr(local_rollout, "roll_out", flaky)  # the rollout threads' call
    patch.setattr(applying, "roll_out", flaky)  # an apply thread's own rollout (chained)
    db = open_database(db_path)
    store = ResultsStore(db, "efailtest01")
    store.create_experiment("test", "test", "test")
    run_ids = store.create_runs(((config, "published") for config in CONFIGS), "test")
    source = LendingSource(store, run_ids)
    session = zenoh.open(coordinator_config(f"tcp/127.0.0.1:{free_port()}"))
    try:
        # No worker process to tell to stop at the end: no grace period for one.
        options = ServiceSettings(local_threads=local_threads, stop_grace_seconds=0.0)
        coordinator = Coordinator(session, "efailtest01", source, store, options,
                                  lending=RunLending("efailtest01", source, store))
        completed = coordinator.run_until_done()
        store.flush()
        return completed
    finally:
        patch.undo()
        session.close()
        db.conn.close()


def _query(db: Path, sql: str) -> list[tuple]:
    with sqlite3.connect(db) as connection:
        return connection.execute(sql).fetchall()


def test_failed_local_rollouts_are_retried_with_identical_results(tmp_path: Path) -> None:
    reference = tmp_path / "reference.db"
    assert _serve(reference, lambda batch: None)
    failed: set[str] = set()

    def fail_once(batch) -> None:  # the first try of every third batch raises
        step = int(batch.batch_id.split(":")[1])
        if step % 3 == 0 and batch.batch_id not in failed:
            failed.add(batch.batch_id)
            raise RuntimeError(f"injected failure of {batch.batch_id}")

    db = tmp_path / "flaky.db"
    assert _serve(db, fail_once)
    assert len(failed) >= 4
    assert generation_rows(db) == generation_rows(reference)
    assert len(generation_rows(db)) == 12
    assert _query(db, "select status from runs") == [("completed",), ("completed",)]
    evaluations = "select run_id, episodes, mean_return, sd_return from evaluations"
    assert _query(db, evaluations) == _query(reference, evaluations)


def test_a_batch_that_always_fails_fails_its_run_only(tmp_path: Path) -> None:
    def fail_stepwise_at_step_2(batch) -> None:
        if batch.batch_id == "1:2":
            raise RuntimeError("injected: this batch never rolls out")

    db = tmp_path / "failing.db"
    assert _serve(db, fail_stepwise_at_step_2)
    assert _query(db, "select id, status from runs order by rowid") == [(1, "failed"),
                                                                      (2, "completed")]
    failures = _query(db, "select kind, detail from events where kind in "
                          "('worker_failure', 'run_failed') order by rowid")
    assert [kind for kind, _ in failures].count("worker_failure") == 3
    assert failures[-1][0] == "run_failed" and "never rolls out" in failures[-1][1]
    assert _query(db, "select count(*) from generations where run_id = 2") == [(6,)]
