"""A step is a function of (config, state) (coordinator/generation.py), and Run is a handle on
its current state (coordinator/run.py); the store knows the state, not the engine."""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

import numpy as np

from bfc.coordinator import generation
from bfc.coordinator import run_checkpoints as checkpoint
from bfc.coordinator.critics.critic_tables import named_tables
from bfc.coordinator.generation import initial_state
from bfc.coordinator.run import Run
from bfc.coordinator.run_records import RunConfig
from bfc.coordinator.service.rollout_threads import roll_out
from bfc.coordinator.store.checkpoint import decode_state, encode_state

STORE = Path(__file__).resolve().parents[2] / "coordinator" / "store"
ENGINE = {"bfc.coordinator.run", "bfc.coordinator.generation", "bfc.coordinator.run_checkpoints",
          "bfc.coordinator.warm_up"}


def _same_batch(first, second) -> bool:
    return all(
        np.array_equal(value, getattr(second, field.name))
        if isinstance(value := getattr(first, field.name), np.ndarray)
        else value == getattr(second, field.name)
        for field in dataclasses.fields(first)
    )


def _strip(record):
    return None if record is None else dataclasses.replace(record, train_seconds=0.0)


def test_advance_is_what_run_apply_does() -> None:
    config = RunConfig("bidi_ens_td_lambda", seed=5, sensing=0, generations=2,
                       evaluation_episodes=2)
    run, state = Run(1, config), initial_state(config)
    while not run.finished:
        batch = run.next_batch()
        assert _same_batch(generation.batch_for(config, state, run.batch_id()), batch)
        trajectories = roll_out(batch)
        advanced = generation.advance(config, state, trajectories, run_id=1)
        assert _strip(advanced.generation) == _strip(run.apply(trajectories))
        state = advanced.state
        assert state.step == run.step
    assert advanced.evaluation == run.evaluation == state.evaluation
    assert np.array_equal(state.cem.move_policies, run.cem_state.move_policies)
    ours = named_tables(run.variant, config.parameters, state.critic)
    theirs = named_tables(run.variant, config.parameters, run.critic_tables)
    assert all(np.array_equal(ours[name], theirs[name]) for name in theirs)


def test_a_batch_is_a_pure_function_of_the_state() -> None:
    config = RunConfig("stepwise", seed=2, sensing=0, generations=3, evaluation_episodes=0)
    state = initial_state(config)
    assert _same_batch(generation.batch_for(config, state, "b"),
                       generation.batch_for(config, state, "b"))


def test_fail_marks_the_run_failed_and_finished() -> None:
    config = RunConfig("no_critic", seed=1, sensing=0, generations=3, evaluation_episodes=0)
    run = Run(1, config)
    run.fail()
    assert run.failed and run.finished and run.state().failed


def test_the_store_round_trips_a_state_byte_for_byte() -> None:
    config = RunConfig("sarsa_ens_td_lambda", seed=4, sensing=0, generations=2,
                       evaluation_episodes=1)
    run = Run(3, config)
    run.apply(roll_out(run.next_batch()))
    blob = checkpoint.dump(run)
    assert encode_state(config, decode_state(3, config, blob)) == blob
    assert checkpoint.dump(checkpoint.load(3, config, blob)) == blob


def test_the_store_imports_no_run_engine() -> None:
    for path in sorted(STORE.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module] + [f"{node.module}.{alias.name}" for alias in node.names]
            elif isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            assert not ENGINE & set(names), f"{path.name} imports {ENGINE & set(names)}"
