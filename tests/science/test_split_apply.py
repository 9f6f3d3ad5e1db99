"""A split apply (critic rovers and CEM kinds on two threads) gives exactly the numbers of an
unsplit one, for every variant."""

from __future__ import annotations

import dataclasses
import threading
from concurrent.futures import ThreadPoolExecutor

import pytest

from bfc.common.domain import rollout
from bfc.coordinator import run_checkpoints as checkpoint
from bfc.coordinator.critics import VariantSpec
from bfc.coordinator.run import Run
from bfc.coordinator.run_records import RunConfig
from bfc.coordinator.science.pieces import Split, run_pieces
from bfc.coordinator.service.compute import ThreadSplit


def drive(run: Run, split: Split | None) -> list:
    rows = []
    while not run.finished:
        batch = run.next_batch()
        trajectories = rollout(batch.move_populations, batch.target_populations,
                               batch.move_members, batch.target_members, batch.seeds,
                               batch.sensing)
        record = run.apply(trajectories, split)
        if record is not None:
            rows.append(dataclasses.replace(record, train_seconds=0.0))
    return rows


def test_a_split_generation_gives_the_same_numbers(variant: VariantSpec) -> None:
    config = RunConfig(variant.name, seed=21, sensing=0, generations=4, evaluation_episodes=2)
    serial, parallel = Run(1, config), Run(1, config)
    with ThreadPoolExecutor(max_workers=1) as executor:
        split_rows = drive(parallel, ThreadSplit(executor))
    assert split_rows == drive(serial, None)
    assert parallel.evaluation == serial.evaluation
    assert checkpoint.dump(parallel) == checkpoint.dump(serial)


def test_pieces_run_on_two_threads_and_errors_wait_for_the_others() -> None:
    threads: list[int] = []
    finished = threading.Event()

    def record() -> int:
        threads.append(threading.get_ident())
        return len(threads)

    def slow_then_finish() -> None:
        finished.wait(0.2)
        finished.set()

    def fail() -> None:
        raise ValueError("piece failed")

    with ThreadPoolExecutor(max_workers=1) as executor:
        split = ThreadSplit(executor)
        assert sorted(split([record, record])) == [1, 2]
        assert len(set(threads)) == 2
        with pytest.raises(ValueError, match="piece failed"):
            split([fail, slow_then_finish])
        assert finished.is_set()  # the failing first piece waited for the second
    assert run_pieces(None, [lambda: 1, lambda: 2]) == [1, 2]
