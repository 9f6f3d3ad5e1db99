"""Local rollout threads (service/rollout_threads.py): same trajectories, split or not."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from bfc.common.domain import rollout
from bfc.coordinator.run import Run, RunConfig
from bfc.coordinator.service.compute import ThreadSplit
from bfc.coordinator.service.rollout_threads import LocalRollouts, roll_out

FIELDS = ("obs", "moves", "targets", "rewards")


def _batches(sensing: int) -> list:
    """A training batch (50 + logging episode) and an evaluation batch of a real run."""
    run = Run(0, RunConfig("no_critic", seed=5, sensing=sensing, generations=2,
                           evaluation_episodes=7))
    batches = []
    while not run.finished:
        batch = run.next_batch()
        batches.append(batch)
        run.apply(roll_out(batch))
    return batches


@pytest.mark.parametrize("sensing", [0, 1])
def test_split_rollout_equals_one_call_of_the_kernel(sensing: int) -> None:
    with ThreadPoolExecutor(max_workers=1) as executor:
        split = ThreadSplit(executor)
        for batch in _batches(sensing):
            whole = rollout(batch.move_populations, batch.target_populations,
                            batch.move_members, batch.target_members, batch.seeds, batch.sensing)
            for trajectories in (roll_out(batch), roll_out(batch, split)):
                for name in FIELDS:
                    assert np.array_equal(getattr(trajectories, name), getattr(whole, name))


def test_threads_are_counted_and_results_come_back() -> None:
    local = LocalRollouts(2)
    batch = _batches(0)[0]
    done = []
    assert local.idle() == 2
    local.start(batch, None, done.append)
    local.start(batch, None, done.append)
    assert local.idle() == 0
    with pytest.raises(RuntimeError, match="no idle"):
        local.start(batch, None, done.append)
    local.shutdown()
    assert len(done) == 2
    first, second = (future.result() for future in done)
    assert all(np.array_equal(getattr(first, n), getattr(second, n)) for n in FIELDS)
    local.finished()
    local.finished()
    assert local.idle() == 2
    local.reserve()  # a rollout another thread runs itself counts too
    assert local.idle() == 1
    local.reserve()
    with pytest.raises(RuntimeError, match="no idle"):
        local.reserve()


def test_no_threads_means_no_local_work() -> None:
    local = LocalRollouts(0)
    assert local.idle() == 0
    with pytest.raises(RuntimeError):
        local.start(_batches(0)[0], None, lambda future: None)
    with pytest.raises(ValueError):
        LocalRollouts(-1)
