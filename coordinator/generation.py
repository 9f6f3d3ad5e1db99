"""One step of a run as functions of (config, state): the generation loop of method §3.

A run alternates :func:`batch_for` (what to roll out) and :func:`advance` (train the critics,
score, evolve). Step s of a run rolls out, in one batch:
- the 50 training teams of generation s (if s < generations), and
- at the last step (s = G), the final evaluation: ``evaluation_episodes`` teams of fresh
  samples of the final distributions (method §5), then
- the logging episode of generation s - 1 (if s >= 1), always last. That team is drawn from
  the populations left by generation s - 1's CEM update and reinsertion, which are exactly
  the populations of step s, so it travels in the same batch and costs no extra round trip.
So a run of G generations takes G + 1 batches. Everything random is derived from the run's root
seed and the generation (common/rng.py), so the results do not depend on who rolled out what.

:func:`initial_state` is a run's state before its first step. :func:`advance` is made of the
public pieces below (:func:`evaluation_record`, :func:`generation_record`, :func:`train_critic`,
:func:`evolve`, :func:`pending_statistics`), so that a caller may time them one by one
(bench/inprocess.py) and still compute the same step.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, replace

import numpy as np

from bfc.common.constants import N_MOVES
from bfc.common.protocol import Batch
from bfc.common.rng import (
    PURPOSE_CEM_SAMPLING,
    PURPOSE_EPISODES,
    PURPOSE_EVALUATION,
    PURPOSE_EVALUATION_POLICIES,
    PURPOSE_INITIAL_POPULATION,
    PURPOSE_LOGGING_TEAM,
    PURPOSE_SHUFFLE,
    generator,
    stream_seeds,
)
from bfc.common.trajectories import Trajectories
from bfc.coordinator.critics import critic_tables, variant
from bfc.coordinator.run_records import EvaluationRecord, GenerationRecord, RunConfig
from bfc.coordinator.run_state import PendingStatistics, RunState
from bfc.coordinator.science import cem
from bfc.coordinator.science.dirichlet_fit import sample_into
from bfc.coordinator.science.pieces import Split


@dataclass(frozen=True)
class Advanced:
    """What :func:`advance` returns: the next state and the records the step finished."""

    state: RunState
    generation: GenerationRecord | None  #: generation step - 1's row, from step 1 on
    evaluation: EvaluationRecord | None  #: the final evaluation, at step G only


def initial_state(config: RunConfig) -> RunState:
    """The state of ``config``'s run before its first step: initial populations (drawn from
    the run's seed), fresh critic tables, step 0."""
    domain = config.parameters.domain
    rovers = domain.rovers
    initial = stream_seeds(config.seed, PURPOSE_INITIAL_POPULATION, -1, 2 * rovers)
    populations = cem.initial_state(initial[:rovers], initial[rovers:], domain,
                                    config.parameters.cem)
    tables = critic_tables.initial_tables(variant(config.variant), config.parameters)
    return RunState(step=0, failed=False, cem=populations, critic=tables, pending=None,
                    evaluation=None)


# -- what a step holds ---------------------------------------------------------------------------


def is_finished(config: RunConfig, state: RunState) -> bool:
    return state.failed or state.step > config.generations


def has_training(config: RunConfig, state: RunState) -> bool:
    return state.step < config.generations


def has_logging(state: RunState) -> bool:
    return state.step >= 1


def has_evaluation(config: RunConfig, state: RunState) -> bool:
    return state.step == config.generations and config.evaluation_episodes > 0


def expected_episodes(config: RunConfig, state: RunState) -> int:
    """Episodes of the step's batch: training, then evaluation, then logging."""
    return (
        (config.parameters.cem.teams if has_training(config, state) else 0)
        + (config.evaluation_episodes if has_evaluation(config, state) else 0)
        + (1 if has_logging(state) else 0)
    )


# -- what to roll out ----------------------------------------------------------------------------


def shuffle_orders(seed: int, generation: int, population: int,
                   rovers: int) -> tuple[np.ndarray, np.ndarray]:
    """int64[4, 50] each: team k of ``generation`` uses member order[i, k] of rover i.

    A pure function, needed by both the batch and the training of a step, so recent ones are
    kept (they are not state; a checkpoint does not need them); each call returns copies."""
    moves, targets = _cached_orders(seed, generation, population, rovers)
    return moves.copy(), targets.copy()


@functools.lru_cache(maxsize=256)
def _cached_orders(seed: int, generation: int, population: int,
                   rovers: int) -> tuple[np.ndarray, np.ndarray]:
    shuffle = generator(seed, PURPOSE_SHUFFLE, generation)
    orders = np.stack([shuffle.permutation(population) for _ in range(2 * rovers)])
    return orders[:rovers], orders[rovers:]


def _orders(config: RunConfig, generation: int) -> tuple[np.ndarray, np.ndarray]:
    return shuffle_orders(config.seed, generation, config.parameters.cem.population,
                          config.parameters.domain.rovers)


def logging_draws(config: RunConfig, generation: int) -> tuple[np.ndarray, np.ndarray]:
    """(int64[8] population members: 4 move then 4 target, uint64[1] episode seed) of the
    logging episode of ``generation``: a pure function of (seed, generation)."""
    logging = generator(config.seed, PURPOSE_LOGGING_TEAM, generation)
    rovers = config.parameters.domain.rovers
    members = logging.integers(0, config.parameters.cem.population, size=2 * rovers)
    return members, logging.integers(0, 2**64, size=1, dtype=np.uint64)


def logging_team(config: RunConfig, state: RunState) -> tuple[np.ndarray, np.ndarray, int]:
    """The logging episode of the step (generation step - 1, step >= 1), before it is
    applied: (float32[4, 80, 5] move policies, float32[4, 80, 4] target policies, episode
    seed), exactly as the batch carries them; enough to replay it (replay.py)."""
    members, seed = logging_draws(config, state.step - 1)
    count = config.parameters.domain.rovers
    rovers = np.arange(count)
    move = state.cem.move_policies[rovers, members[:count]].astype(np.float32)
    target = state.cem.target_policies[rovers, members[count:]].astype(np.float32)
    return move, target, int(seed[0])


def evaluation_policies(config: RunConfig, state: RunState) -> tuple[np.ndarray, np.ndarray]:
    """Fresh samples of the final distributions: float64[4, N, 80, 5] and [4, N, 80, 4];
    evaluation team k is sample k of every population."""
    count = config.evaluation_episodes
    domain = config.parameters.domain
    rovers, obs = domain.rovers, domain.observations
    seeds = stream_seeds(config.seed, PURPOSE_EVALUATION_POLICIES, state.step, 2 * rovers)
    move = np.empty((rovers, count, obs, N_MOVES))
    target = np.empty((rovers, count, obs, domain.target_types))
    for rover in range(rovers):
        sample_into(state.cem.move_alpha[rover], seeds[rover], move[rover])
        sample_into(state.cem.target_alpha[rover], seeds[rovers + rover], target[rover])
    return move, target


def batch_for(config: RunConfig, state: RunState, batch_id: str) -> Batch:
    """The batch of the state's step. Pure: the same state always gives the same batch."""
    seed, step = config.seed, state.step
    rovers, teams = config.parameters.domain.rovers, config.parameters.cem.teams
    move_members, target_members, seeds = [], [], []
    if has_training(config, state):
        move_order, target_order = _orders(config, step)
        move_members.append(move_order.T)  # team k, rover i -> member order[i, k]
        target_members.append(target_order.T)
        seeds.append(stream_seeds(seed, PURPOSE_EPISODES, step, teams))
    if has_logging(state):
        members, logging_seed = logging_draws(config, step - 1)
        move_members.append(members[None, :rovers])
        target_members.append(members[None, rovers:])
        seeds.append(logging_seed)
    move_populations = state.cem.move_policies
    target_populations = state.cem.target_policies
    if has_evaluation(config, state):
        move_extra, target_extra = evaluation_policies(config, state)
        move_populations = np.concatenate([move_populations, move_extra], axis=1)
        target_populations = np.concatenate([target_populations, target_extra], axis=1)
        extra = config.parameters.cem.population + np.arange(config.evaluation_episodes)
        team = np.repeat(extra[:, None], rovers, axis=1)
        move_members.insert(0, team)
        target_members.insert(0, team)
        seeds.insert(0, stream_seeds(seed, PURPOSE_EVALUATION, step, len(extra)))
    return Batch(
        batch_id=batch_id,
        sensing=config.sensing,
        move_populations=move_populations.astype(np.float32),
        target_populations=target_populations.astype(np.float32),
        move_members=np.ascontiguousarray(np.concatenate(move_members), dtype=np.int64),
        target_members=np.ascontiguousarray(np.concatenate(target_members), dtype=np.int64),
        seeds=np.concatenate(seeds).astype(np.uint64),
        domain=config.parameters.domain,
    )


# -- what came back: the pieces of advance -------------------------------------------------------


def evaluation_record(evaluation: Trajectories) -> EvaluationRecord:
    """The final evaluation of its episodes' returns."""
    returns = evaluation.returns()
    return EvaluationRecord(
        episodes=len(returns),
        mean_return=float(returns.mean()),
        sd_return=float(returns.std(ddof=1)) if len(returns) > 1 else 0.0,
    )


def generation_record(config: RunConfig, state: RunState,
                      logging: Trajectories) -> GenerationRecord:
    """Generation step - 1's row: its pending statistics and its logging episode, scored by
    the critic as that generation left it (the logging episode trains nothing)."""
    pending = state.pending
    assert pending is not None
    spec = variant(config.variant)
    score = float(logging.returns()[0])
    critic_f: float | None = None
    critic_error: float | None = None
    if spec.has_critic:
        move_fitness, _ = critic_tables.evaluate(spec, config.parameters, state.critic, logging)
        critic_f = float(move_fitness[0, 0])
        critic_error = (critic_f - score) ** 2
    return GenerationRecord(
        generation=state.step - 1,
        score=score,
        trace_lambda=None if math.isnan(pending.trace_lambda) else pending.trace_lambda,
        mean_fitness=pending.mean_fitness,
        best_fitness=pending.best_fitness,
        mean_return=pending.mean_return,
        best_return=pending.best_return,
        critic_f=critic_f,
        critic_error=critic_error,
        train_seconds=pending.train_seconds,
    )


def train_critic(config: RunConfig, state: RunState, training: Trajectories,
                 split: Split | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(move_fitness, target_fitness) of generation ``state.step``'s teams; trains
    ``state.critic`` in place (critic_tables.train_and_score)."""
    return critic_tables.train_and_score(variant(config.variant), config.parameters,
                                         state.critic, training, state.step, split)


def evolve(config: RunConfig, state: RunState, move_fitness: np.ndarray,
           target_fitness: np.ndarray, split: Split | None = None) -> cem.CemState:
    """The populations after generation ``state.step``'s CEM update (method §2)."""
    generation, rovers = state.step, config.parameters.domain.rovers
    move_order, target_order = _orders(config, generation)
    sampling = stream_seeds(config.seed, PURPOSE_CEM_SAMPLING, generation, 2 * rovers)
    return cem.update(state.cem, move_fitness, target_fitness, move_order, target_order,
                      sampling[:rovers], sampling[rovers:], split, config.parameters.cem)


def pending_statistics(config: RunConfig, state: RunState, training: Trajectories,
                       move_fitness: np.ndarray, target_fitness: np.ndarray,
                       started: float) -> PendingStatistics:
    """Generation ``state.step``'s statistics, to wait for its logging episode; its
    ``train_seconds`` run from ``started`` (a perf_counter reading) to now."""
    returns = training.returns()
    both = np.concatenate([move_fitness.ravel(), target_fitness.ravel()])
    return PendingStatistics(
        trace_lambda=variant(config.variant).lambda_for(state.step, config.parameters),
        mean_fitness=float(both.mean()),
        best_fitness=float(both.max()),
        mean_return=float(returns.mean()),
        best_return=float(returns.max()),
        train_seconds=time.perf_counter() - started,
    )


def check_episodes(config: RunConfig, state: RunState, trajectories: Trajectories,
                   run_id: int) -> None:
    """ValueError unless ``trajectories`` holds exactly the step's episodes."""
    expected = expected_episodes(config, state)
    if trajectories.episodes != expected:
        raise ValueError(f"run {run_id} step {state.step}: expected {expected} "
                         f"episodes, got {trajectories.episodes}")


def advance(config: RunConfig, state: RunState, trajectories: Trajectories,
            split: Split | None = None, run_id: int = 0) -> Advanced:
    """Consume the step's trajectories: the next state and the records the step finished.

    Takes ownership of ``state``: its critic tables are trained in place, so the caller must
    not use ``state`` afterwards. Copying them instead would cost bidi_ens_td_lambda's step
    (6.3 ms, bench inprocess) 4.4 ms more for its 15 MB of tables, array by array, and 38 ms
    through critic_tables.copy_tables (which keeps their interleaving; 2026-12-22, 2 cores).
    ``split``: run the critic and CEM kernels in independent pieces (science/pieces.py), on
    more threads when the caller has idle cores; the results are the same either way.
    ``run_id`` names the run in the error of a batch with the wrong number of episodes."""
    started = time.perf_counter()
    check_episodes(config, state, trajectories, run_id)
    evaluation = None
    if has_evaluation(config, state):
        evaluation = evaluation_record(
            trajectories.select(slice(0, config.evaluation_episodes)))
    record = None
    if has_logging(state):
        record = generation_record(config, state, trajectories.select(slice(-1, None)))
    populations, pending = state.cem, None
    if has_training(config, state):
        training = trajectories.select(slice(0, config.parameters.cem.teams))
        move_fitness, target_fitness = train_critic(config, state, training, split)
        populations = evolve(config, state, move_fitness, target_fitness, split)
        pending = pending_statistics(config, state, training, move_fitness, target_fitness,
                                     started)
    after = replace(state, step=state.step + 1, cem=populations, pending=pending,
                    evaluation=evaluation or state.evaluation)
    return Advanced(after, record, evaluation)
