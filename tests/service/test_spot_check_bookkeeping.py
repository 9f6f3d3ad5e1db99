"""Spot-check bookkeeping (verification.py), the worker's choice of coordinator (choice.py)
and the store's rewind: the pure parts, with explicit clocks and seeded choosers."""

from __future__ import annotations

import random
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from bfc.coordinator.run_records import GenerationRecord, RunConfig
from bfc.coordinator.service.verification import RunHistory, WorkerTrust, same_trajectories
from bfc.coordinator.store.results_store import ResultsStore, open_database
from bfc.workers.choice import FIRST_BACKOFF_SECONDS, MAX_BACKOFF_SECONDS, CoordinatorChoice
from tests.support.hostile import zeros


def test_probation_checks_every_result_then_a_fraction() -> None:
    trust = WorkerTrust(probation=3, fraction=0.25, chooser=random.Random(1))
    assert [trust.should_check("w") for _ in range(3)] == [True, True, True]
    later = [trust.should_check("w") for _ in range(4000)]
    assert 0.22 < sum(later) / len(later) < 0.28
    assert trust.should_check("new")  # each worker has its own probation
    assert trust.quarantine("w", "run 1 step 2") and not trust.quarantine("w", "again")
    assert trust.is_quarantined("w") and not trust.is_quarantined("new")


def test_a_fraction_outside_zero_to_one_is_refused() -> None:
    with pytest.raises(ValueError):
        WorkerTrust(fraction=1.5)


def test_trajectories_compare_bit_for_bit() -> None:
    first, second = zeros(2), zeros(2)
    assert same_trajectories(first, second)
    second.rewards[1, 99] = 1
    assert not same_trajectories(first, second)
    assert not same_trajectories(zeros(2), zeros(3))


def test_a_rewind_goes_to_the_latest_snapshot_before_the_first_unchecked_result() -> None:
    history = RunHistory(keep=2, snapshot_seconds=10.0)
    dumps = iter([b"s3", b"s8", b"s20"])
    history.before_unchecked(1, 3, "a", now=0.0, dump=lambda: next(dumps))  # snapshot at 3
    history.before_unchecked(1, 5, "b", now=5.0, dump=lambda: next(dumps))  # too soon
    history.before_unchecked(1, 8, "a", now=10.0, dump=lambda: next(dumps))  # snapshot at 8
    assert history.rewind_point(1, "a") == (3, b"s3")
    assert history.rewind_point(1, "b") == (3, b"s3")  # 8 is after b's first (5)
    history.before_unchecked(1, 20, "c", now=30.0, dump=lambda: next(dumps))  # drops 3
    assert history.rewind_point(1, "a") == (0, None)  # nothing that old: the start
    assert history.rewind_point(1, "c") == (20, b"s20")
    assert sorted(history.runs_with("a")) == [1] and history.runs_with("z") == []
    history.rewound(1, 8)
    assert history.runs_with("c") == [] and history.runs_with("b") == [1]
    history.finish(1)
    assert history.finished == {1: {"a", "b"}} and history.runs_with("a") == []


def test_a_worker_tries_every_coordinator_and_backs_off_the_silent_ones() -> None:
    choice = CoordinatorChoice(jitter=random.Random(0))
    assert choice.pick(["e2", "0"], now=0.0) == "0"  # the fake sorts first
    delays = [choice.failed("0", now=0.0) for _ in range(12)]
    assert FIRST_BACKOFF_SECONDS * 0.5 <= delays[0] <= FIRST_BACKOFF_SECONDS * 1.5
    assert max(delays) <= MAX_BACKOFF_SECONDS * 1.5 and delays[-1] >= MAX_BACKOFF_SECONDS * 0.5
    assert choice.pick(["e2", "0"], now=1.0) == "e2"
    choice.failed("e2", now=1.0)
    assert choice.pick(["e2", "0"], now=1.1) is None  # both backed off: wait
    assert 0.05 <= choice.next_try(now=1.1) <= 1.0
    choice.answered("0")
    assert choice.pick(["e2", "0"], now=1.1) == "0"


def test_a_pinned_worker_serves_only_its_experiment() -> None:
    choice = CoordinatorChoice(pinned="e2")
    assert choice.pick(["0", "e1"], now=0.0) is None
    assert choice.pick(["0", "e1", "e2"], now=0.0) == "e2"


def _record(generation: int) -> GenerationRecord:
    return GenerationRecord(generation=generation, score=float(generation), trace_lambda=None,
                            mean_fitness=1.0, best_fitness=2.0, mean_return=1.0,
                            best_return=2.0, critic_f=None, critic_error=None,
                            train_seconds=0.1)


def test_a_rewind_deletes_stored_and_buffered_rows_from_its_generation(tmp_path: Path) -> None:
    store = ResultsStore(open_database(tmp_path / "r.db"), "e1")
    store.create_experiment("test", "v", "host", {})
    (run_id,) = store.create_runs([(RunConfig("stepwise", seed=1, sensing=0, generations=9),
                                    "stepwise")], "v")
    for generation in range(5):
        store.add_generation(run_id, _record(generation), generation + 1)
    store.add_checkpoint(run_id, 6, b"late")
    store.flush()
    for generation in range(5, 7):
        store.add_generation(run_id, _record(generation), generation + 1)
    store.rewind(run_id, 3, (4, b"state at step 4"))
    store.add_generation(run_id, _record(3), 4)  # computed again
    store.flush()
    with sqlite3.connect(tmp_path / "r.db") as connection:
        rows = connection.execute("select generation from generations where run_id = ? "
                                  "order by generation", [run_id]).fetchall()
        checkpoints = connection.execute("select step, state from checkpoints").fetchall()
    assert [row[0] for row in rows] == [0, 1, 2, 3]
    assert checkpoints == [(4, b"state at step 4")]
    assert store.mismatched_rows == 0


def test_numpy_is_what_the_check_compares() -> None:
    """(A guard for the check above: arrays of another dtype are not 'the same'.)"""
    first = zeros(1)
    other = zeros(1)
    other = type(other)(obs=other.obs.astype(np.int64), moves=other.moves,
                        targets=other.targets, rewards=other.rewards)
    assert not same_trajectories(first, other)
