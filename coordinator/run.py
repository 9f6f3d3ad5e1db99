"""One run of the experiment as a pure state machine: the generation loop of method §3.

A run alternates ``next_batch()`` (what to roll out) and ``apply(trajectories)`` (train the
critics, score, evolve). Step s of a run rolls out, in one batch:
- the 50 training teams of generation s (if s < generations), and
- at the last step (s = G), the final evaluation: ``evaluation_episodes`` teams of fresh
  samples of the final distributions (method §5), then
- the logging episode of generation s - 1 (if s >= 1), always last. That team is drawn from
  the populations left by generation s - 1's CEM update and reinsertion, which are exactly
  the populations of step s, so it travels in the same batch and costs no extra round trip.
So a run of G generations takes G + 1 batches. Everything random is derived from the run's root
seed and the generation (common/rng.py), so the results do not depend on who rolled out what.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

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
from bfc.coordinator.critics import FitnessCritic, variant
from bfc.coordinator.run_records import EvaluationRecord, GenerationRecord, RunConfig
from bfc.coordinator.science import cem
from bfc.coordinator.science.dirichlet_fit import sample_into
from bfc.coordinator.science.pieces import Split

#: Timing hook of :meth:`Run.apply` (the bench's): called with a mark name at each phase
#: boundary ("log", "logged", "critic", "criticised", "cem", "evolved"). None costs nothing.
PhaseTimer = Callable[[str], None]


@dataclass(frozen=True)
class PendingStatistics:
    """The statistics of the last trained generation, waiting for its logging episode."""

    trace_lambda: float
    mean_fitness: float
    best_fitness: float
    mean_return: float
    best_return: float
    train_seconds: float


@dataclass(frozen=True)
class RunState:
    """Everything a run is at a step boundary: enough to continue it exactly (a checkpoint).
    Every random draw derives from (root seed, purpose, generation), so no RNG state is kept."""

    step: int
    failed: bool
    cem: cem.CemState
    critic: dict[str, np.ndarray]  #: the critic's tables, as FitnessCritic.state() names them
    pending: PendingStatistics | None
    evaluation: EvaluationRecord | None


class Run:
    """The mutable state of one run: CEM populations, critics, step counter."""

    def __init__(self, run_id: int, config: RunConfig) -> None:
        self.run_id = run_id
        self.config = config
        #: the run's domain, CEM and critic parameters (config.parameters)
        self.parameters = config.parameters
        self.domain = config.parameters.domain
        self._rovers = self.domain.rovers
        self._teams = config.parameters.cem.teams
        self.variant = variant(config.variant)
        self.critic: FitnessCritic = self.variant.create(config.parameters)
        rovers = self._rovers
        initial = stream_seeds(config.seed, PURPOSE_INITIAL_POPULATION, -1, 2 * rovers)
        self.cem_state = cem.initial_state(
            initial[:rovers], initial[rovers:], self.domain, config.parameters.cem
        )
        self.step = 0
        self._pending: PendingStatistics | None = None
        self._orders: tuple[int, np.ndarray, np.ndarray] | None = None  # see _shuffle_orders
        #: the final evaluation, once the last step has been applied
        self.evaluation: EvaluationRecord | None = None
        #: set when the run cannot go on (a batch failed on every worker that tried it)
        self.failed = False

    # -- state ------------------------------------------------------------------------------

    def state(self) -> RunState:
        """The run's state between two steps (not while an apply is running)."""
        return RunState(self.step, self.failed, self.cem_state, self.critic.state(),
                        self._pending, self.evaluation)

    @classmethod
    def from_state(cls, run_id: int, config: RunConfig, state: RunState) -> Run:
        """The run of ``config`` continued from ``state`` (what :meth:`state` returned)."""
        run = cls(run_id, config)
        run.step = state.step
        run.failed = state.failed
        run.cem_state = state.cem
        run.critic.load_state(state.critic)
        run._pending = state.pending
        run.evaluation = state.evaluation
        return run

    # -- what to roll out --------------------------------------------------------------------

    @property
    def finished(self) -> bool:
        return self.failed or self.step > self.config.generations

    @property
    def generations_done(self) -> int:
        """Generations whose row is complete (logged score known)."""
        return min(max(0, self.step - 1), self.config.generations)

    def batch_id(self) -> str:
        return f"{self.run_id}:{self.step}"

    def _has_training(self) -> bool:
        return self.step < self.config.generations

    def _has_logging(self) -> bool:
        return self.step >= 1

    def next_batch(self) -> Batch:
        """The batch of the current step. Pure: the same state always gives the same batch."""
        if self.finished:
            raise RuntimeError(f"run {self.run_id} is finished")
        seed, step = self.config.seed, self.step
        rovers, teams = self._rovers, self._teams
        move_members, target_members, seeds = [], [], []
        if self._has_training():
            move_order, target_order = self._shuffle_orders(step)
            move_members.append(move_order.T)  # team k, rover i -> member order[i, k]
            target_members.append(target_order.T)
            seeds.append(stream_seeds(seed, PURPOSE_EPISODES, step, teams))
        if self._has_logging():
            members, logging_seed = self.logging_draws(step - 1)
            move_members.append(members[None, :rovers])
            target_members.append(members[None, rovers:])
            seeds.append(logging_seed)
        move_populations = self.cem_state.move_policies
        target_populations = self.cem_state.target_policies
        if self._has_evaluation():
            move_extra, target_extra = self._evaluation_policies()
            move_populations = np.concatenate([move_populations, move_extra], axis=1)
            target_populations = np.concatenate([target_populations, target_extra], axis=1)
            extra = self.parameters.cem.population + np.arange(self.config.evaluation_episodes)
            team = np.repeat(extra[:, None], rovers, axis=1)
            move_members.insert(0, team)
            target_members.insert(0, team)
            seeds.insert(0, stream_seeds(seed, PURPOSE_EVALUATION, step, len(extra)))
        return Batch(
            batch_id=self.batch_id(),
            sensing=self.config.sensing,
            move_populations=move_populations.astype(np.float32),
            target_populations=target_populations.astype(np.float32),
            move_members=np.ascontiguousarray(np.concatenate(move_members), dtype=np.int64),
            target_members=np.ascontiguousarray(np.concatenate(target_members), dtype=np.int64),
            seeds=np.concatenate(seeds).astype(np.uint64),
            domain=self.config.parameters.domain,
        )

    def logging_draws(self, generation: int) -> tuple[np.ndarray, np.ndarray]:
        """(int64[8] population members: 4 move then 4 target, uint64[1] episode seed) of the
        logging episode of ``generation``: a pure function of (seed, generation)."""
        logging = generator(self.config.seed, PURPOSE_LOGGING_TEAM, generation)
        members = logging.integers(0, self.parameters.cem.population, size=2 * self._rovers)
        return members, logging.integers(0, 2**64, size=1, dtype=np.uint64)

    def logging_team(self) -> tuple[np.ndarray, np.ndarray, int]:
        """The logging episode of this step (generation step - 1, step >= 1), before
        :meth:`apply`: (float32[4, 80, 5] move policies, float32[4, 80, 4] target policies,
        episode seed), exactly as the batch carries them; enough to replay it (replay.py)."""
        members, seed = self.logging_draws(self.step - 1)
        count = self._rovers
        rovers = np.arange(count)
        move = self.cem_state.move_policies[rovers, members[:count]].astype(np.float32)
        target = self.cem_state.target_policies[rovers, members[count:]].astype(np.float32)
        return move, target, int(seed[0])

    def _shuffle_orders(self, generation: int) -> tuple[np.ndarray, np.ndarray]:
        """int64[4, 50] each: team k of ``generation`` uses member order[i, k] of rover i.

        A pure function of (seed, generation), needed by both next_batch and _train of a step:
        the last one computed is kept (it is not state; a checkpoint does not need it)."""
        cached = self._orders
        if cached is not None and cached[0] == generation:
            return cached[1], cached[2]
        shuffle = generator(self.config.seed, PURPOSE_SHUFFLE, generation)
        population, rovers = self.parameters.cem.population, self._rovers
        orders = np.stack([shuffle.permutation(population) for _ in range(2 * rovers)])
        self._orders = (generation, orders[:rovers], orders[rovers:])
        return self._orders[1], self._orders[2]

    def _has_evaluation(self) -> bool:
        return self.step == self.config.generations and self.config.evaluation_episodes > 0

    def _evaluation_policies(self) -> tuple[np.ndarray, np.ndarray]:
        """Fresh samples of the final distributions: float64[4, N, 80, 5] and [4, N, 80, 4];
        evaluation team k is sample k of every population."""
        count = self.config.evaluation_episodes
        rovers, obs = self._rovers, self.domain.observations
        seeds = stream_seeds(self.config.seed, PURPOSE_EVALUATION_POLICIES, self.step, 2 * rovers)
        move = np.empty((rovers, count, obs, N_MOVES))
        target = np.empty((rovers, count, obs, self.domain.target_types))
        for rover in range(rovers):
            sample_into(self.cem_state.move_alpha[rover], seeds[rover], move[rover])
            sample_into(self.cem_state.target_alpha[rover], seeds[rovers + rover], target[rover])
        return move, target

    def expected_episodes(self) -> int:
        return (
            (self._teams if self._has_training() else 0)
            + (self.config.evaluation_episodes if self._has_evaluation() else 0)
            + (1 if self._has_logging() else 0)
        )

    # -- what came back ----------------------------------------------------------------------

    def apply(
        self,
        trajectories: Trajectories,
        split: Split | None = None,
        timer: PhaseTimer | None = None,
    ) -> GenerationRecord | None:
        """Consume the current step's trajectories; return the finished generation's row.

        ``split``: run the critic and CEM kernels in independent pieces (science/pieces.py),
        on more threads when the caller has idle cores; the results are the same either way.
        ``timer``: see :data:`PhaseTimer`."""
        started = time.perf_counter()
        if trajectories.episodes != self.expected_episodes():
            raise ValueError(
                f"run {self.run_id} step {self.step}: expected {self.expected_episodes()} "
                f"episodes, got {trajectories.episodes}"
            )
        record = None
        if self._has_evaluation():
            returns = trajectories.select(slice(0, self.config.evaluation_episodes)).returns()
            self.evaluation = EvaluationRecord(
                episodes=len(returns),
                mean_return=float(returns.mean()),
                sd_return=float(returns.std(ddof=1)) if len(returns) > 1 else 0.0,
            )
        if self._has_logging():
            if timer is not None:
                timer("log")
            record = self._log(trajectories.select(slice(-1, None)))
            if timer is not None:
                timer("logged")
        if self._has_training():
            self._train(trajectories.select(slice(0, self._teams)), started, split, timer)
        self.step += 1
        return record

    def _log(self, logging: Trajectories) -> GenerationRecord:
        # The logging episode trains nothing; the critic is read as generation step-1 left it.
        pending = self._pending
        assert pending is not None
        score = float(logging.returns()[0])
        critic_f: float | None = None
        critic_error: float | None = None
        if self.variant.has_critic:
            move_fitness, _ = self.critic.evaluate(logging)
            critic_f = float(move_fitness[0, 0])
            critic_error = (critic_f - score) ** 2
        self._pending = None
        return GenerationRecord(
            generation=self.step - 1,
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

    def _train(self, training: Trajectories, started: float, split: Split | None,
               timer: PhaseTimer | None) -> None:
        generation = self.step
        move_order, target_order = self._shuffle_orders(generation)
        trace_lambda = self.critic.lambda_for(generation)
        if timer is not None:
            timer("critic")
        move_fitness, target_fitness = self.critic.train_and_score(training, generation, split)
        if timer is not None:
            timer("criticised")
        rovers = self._rovers
        sampling = stream_seeds(self.config.seed, PURPOSE_CEM_SAMPLING, generation, 2 * rovers)
        if timer is not None:
            timer("cem")
        self.cem_state = cem.update(
            self.cem_state,
            move_fitness,
            target_fitness,
            move_order,
            target_order,
            sampling[:rovers],
            sampling[rovers:],
            split,
            self.parameters.cem,
        )
        if timer is not None:
            timer("evolved")
        returns = training.returns()
        both = np.concatenate([move_fitness.ravel(), target_fitness.ravel()])
        self._pending = PendingStatistics(
            trace_lambda=trace_lambda,
            mean_fitness=float(both.mean()),
            best_fitness=float(both.max()),
            mean_return=float(returns.mean()),
            best_return=float(returns.max()),
            train_seconds=time.perf_counter() - started,
        )


def warm_up(variants: list[str], on_variant: Callable[[int, int, str], None] | None = None,
            domains: list | None = None) -> None:
    """Compile (or load from numba's cache) every kernel the given variants use, by driving a
    one-generation throwaway run of each in-process, so the service loop never stalls on a
    compile while workers wait (and batches pass their deadline); and the rollout kernel of
    each of ``domains`` (DomainParameters: one kernel per domain, common/domain.py).
    ``on_variant(index, count, name)`` is called before each variant's (for a progress
    display)."""
    from bfc.common.domain import rollout
    from bfc.common.interrupts import compiling
    from bfc.common.parameters import Parameters

    names = list(dict.fromkeys(variants))
    with compiling():
        _warm_up(names, on_variant, rollout)
        for domain in dict.fromkeys(domains or []):
            config = RunConfig("no_critic", seed=0, sensing=0, generations=1,
                               evaluation_episodes=0, parameters=Parameters(domain=domain))
            batch = Run(0, config).next_batch()
            rollout(batch.move_populations, batch.target_populations, batch.move_members,
                    batch.target_members, batch.seeds, batch.sensing, domain=domain)


def _warm_up(names: list[str], on_variant: Callable[[int, int, str], None] | None,
             rollout: Callable) -> None:
    for index, name in enumerate(names):
        if on_variant is not None:
            on_variant(index, len(names), name)
        run = Run(0, RunConfig(name, seed=0, sensing=0, generations=1, evaluation_episodes=1))
        while not run.finished:
            batch = run.next_batch()
            run.apply(
                rollout(
                    batch.move_populations,
                    batch.target_populations,
                    batch.move_members,
                    batch.target_members,
                    batch.seeds,
                    batch.sensing,
                )
            )
