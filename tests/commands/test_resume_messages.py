"""What restoring a run says (issue 22): a fresh run says nothing at the default log level,
and a resumed one counts generations, not steps."""

from __future__ import annotations

import logging

import pytest

from bfc.common.batch_rollout import roll_out
from bfc.coordinator.run import Run
from bfc.coordinator.run_checkpoints import dump, restore_run
from bfc.coordinator.run_records import RunConfig
from bfc.coordinator.store.run_config import config_to_json

CONFIG = RunConfig("no_critic", seed=2, sensing=0, generations=5, evaluation_episodes=0)


def test_a_fresh_run_is_not_announced(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.INFO, logger="bfc"):
        restore_run(1, config_to_json(CONFIG), None)
    assert not caplog.records


def test_a_resumed_run_counts_generations(caplog: pytest.LogCaptureFixture) -> None:
    run = Run(1, CONFIG)
    for _ in range(4):
        run.apply(roll_out(run.next_batch()))
    with caplog.at_level(logging.INFO, logger="bfc"):
        restore_run(1, config_to_json(CONFIG), dump(run))
    assert [record.getMessage() for record in caplog.records] == [
        "run 1 continues from its checkpoint, 3 of 5 generations done"]
