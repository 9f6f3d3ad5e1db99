"""The six ensemble (EEFCLT) critic variants of Table 1 (method §4.3, 4.4).

| CLI name              | tables                         | targets              | C(o, a)    |
|-----------------------|--------------------------------|----------------------|------------|
| `bidi_ens_td_lambda`  | Q-ens, U-ens, combined         | Q forward, U reverse | combined V |
| `bidi_ens_td0`        | same, TD(0) schedule           |                      |            |
| `bidi_ens_td1`        | same, TD(1) schedule           |                      |            |
| `sarsa_ens_td_lambda` | Q-ens                          | forward              | V          |
| `adv_ens_td_lambda`   | Q-ens, V-ens, combined (q - v) | both forward         | combined V |
| `stepwise_ens`        | ens                            | G at every step      | V          |

Each variant owns :class:`~bfc.coordinator.critics.ensemble_storage.EnsembleTables` of its 8
critics (critic index = rover): "move" / "target" (single-ensemble variants) or "move_q",
"target_q", "move_combined", "target_combined" on (obs, action) keys (400 moving, 320
targeting), and for the combined variants "u" (Bidirectional) or "v" (Advantage) on the 80
obs keys, one per rover, shared by its two critics (see ensemble_kernels). Each Q ensemble
is stored interleaved with its combined ensemble (EnsembleTables.zeros_interleaved). A
generation is one numba kernel call (ensemble_kernels); state() names arrays
"table.field" (ensemble_tables.TABLE_FIELDS).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import ClassVar

import numpy as np

from bfc.common.constants import N_MOVES
from bfc.common.parameters import DEFAULT_PARAMETERS, DomainParameters, Parameters
from bfc.common.trajectories import Trajectories
from bfc.coordinator.critics.base import FitnessCritic
from bfc.coordinator.critics.ensemble_generation_kernels import (
    train_combined_generation,
    train_single_generation,
)
from bfc.coordinator.critics.ensemble_storage import EnsembleTables
from bfc.coordinator.critics.ensemble_update_kernels import evaluate_kernel
from bfc.coordinator.critics.schedules import lambda_td0, lambda_td1, lambda_td_lambda
from bfc.coordinator.science.pieces import Split, rover_ranges, run_pieces


def _checked_arrays(trajectories: Trajectories, domain: DomainParameters) -> tuple[np.ndarray, ...]:
    """(obs, moves, targets, rewards) of full-length episodes, validated for the kernels
    (Trajectories.validate), which index tables with these values unchecked."""
    checked = trajectories.validate(steps=domain.steps, domain=domain)
    return checked.obs, checked.moves, checked.targets, checked.rewards


class _EnsembleCritic(FitnessCritic):
    """Shared bookkeeping: the tables, the generation clock check, evaluate and state."""

    #: Table names -> kind of keys: "move" (obs, move), "target" (obs, target type) or
    #: "obs"; "move*" / "target*" tables are the policy critics'.
    table_keys: ClassVar[dict[str, str]]
    #: Lambda schedule (method §4.6); None for the variants without traces (lambda_for is NaN).
    schedule: ClassVar[Callable[[int, float], float] | None] = None
    #: Name of the moving / targeting table whose V is C(o, a).
    move_output: ClassVar[str]
    target_output: ClassVar[str]

    def __init__(self, parameters: Parameters = DEFAULT_PARAMETERS) -> None:
        super().__init__(parameters)
        self._domain = self.parameters.domain
        self._tables = self._fresh_tables()
        # Generation of the last train_and_score (None: never trained), to refuse a clock that
        # runs backwards, which would make q (g - g_last) negative.
        self._latest_generation: int | None = None

    def _keys(self, kind: str) -> int:
        domain = self._domain
        return {"move": domain.move_keys, "target": domain.target_keys,
                "obs": domain.observations}[kind]

    def _fresh_tables(self) -> dict[str, EnsembleTables]:
        interleaved = self._interleaved_tables()
        domain = self._domain
        return {
            name: interleaved.get(name)
            or EnsembleTables.zeros(domain.rovers, self._keys(kind), domain.steps)
            for name, kind in self.table_keys.items()
        }

    def _interleaved_tables(self) -> dict[str, EnsembleTables]:
        """Tables to allocate side by side instead (see EnsembleTables.zeros_interleaved)."""
        return {}

    def lambda_for(self, generation: int) -> float:
        schedule = type(self).schedule
        if schedule is None:
            return math.nan
        return schedule(generation, self.parameters.critic.lambda_constant)

    def _start_generation(self, generation: int) -> None:
        if generation < 0:
            raise ValueError(f"generation must be >= 0, got {generation}")
        if self._latest_generation is not None and generation < self._latest_generation:
            raise ValueError(
                f"generation {generation} precedes the last one trained ({self._latest_generation})"
            )
        self._latest_generation = int(generation)

    def _outputs(self, episodes: int) -> tuple[np.ndarray, np.ndarray]:
        rovers = self._domain.rovers
        return np.zeros((episodes, rovers)), np.zeros((episodes, rovers))

    def _weights(self) -> tuple[float, float, float]:
        """(q, the combined ensemble's q, omega = 1 / measurement variance) for the kernels."""
        critic = self.parameters.critic
        return (float(critic.process_noise), float(critic.combined_process_noise),
                1.0 / critic.measurement_variance)

    def evaluate(self, trajectories: Trajectories) -> tuple[np.ndarray, np.ndarray]:
        obs, moves, targets, _ = _checked_arrays(trajectories, self._domain)
        move_fitness, target_fitness = self._outputs(trajectories.episodes)
        move_aggregate = self._tables[self.move_output].aggregate
        target_aggregate = self._tables[self.target_output].aggregate
        evaluate_kernel(obs, moves, N_MOVES, move_aggregate, move_fitness)
        evaluate_kernel(obs, targets, self._domain.target_types, target_aggregate, target_fitness)
        return move_fitness, target_fitness

    def tables(self, name: str) -> EnsembleTables:
        """The live tables ``name`` (for tests and inspection; mutating them changes the critic)."""
        return self._tables[name]

    def state(self) -> dict[str, np.ndarray]:
        state: dict[str, np.ndarray] = {}
        for name, tables in self._tables.items():
            state.update(tables.to_state(name))
        return state

    def load_state(self, state: dict[str, np.ndarray]) -> None:
        expected = set(self.state())
        if set(state) != expected:
            missing = sorted(expected - set(state))
            extra = sorted(set(state) - expected)
            raise ValueError(f"{self.name} state: missing {missing}, unexpected {extra}")
        # Into fresh tables first, so that a bad state leaves this critic as it was.
        tables = self._fresh_tables()
        for name, table in tables.items():
            table.load_state(name, state)
        self._tables = tables
        latest = max(table.last_generation() for table in tables.values())
        trained = any(table.weight.any() for table in tables.values())
        self._latest_generation = latest if trained else None


class _SingleEnsembleCritic(_EnsembleCritic):
    """One plain ensemble per critic, C = V (SARSA or Step-Wise targets)."""

    stepwise: ClassVar[bool]
    move_output = "move"
    target_output = "target"
    table_keys = {"move": "move", "target": "target"}

    def train_and_score(
        self, trajectories: Trajectories, generation: int, split: Split | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        obs, moves, targets, rewards = _checked_arrays(trajectories, self._domain)
        noise, _, omega = self._weights()
        self._start_generation(generation)
        move_fitness, target_fitness = self._outputs(trajectories.episodes)
        arguments = (
            obs,
            moves,
            targets,
            rewards,
            self.lambda_for(generation),
            generation,
            self.stepwise,
            *self._tables["move"].arrays(),
            *self._tables["target"].arrays(),
            noise,
            omega,
            self._domain.target_types,
            move_fitness,
            target_fitness,
        )
        run_pieces(split, [
            lambda rovers=rovers: train_single_generation(*arguments, *rovers)
            for rovers in rover_ranges(split, self._domain.rovers)
        ])
        return move_fitness, target_fitness


class _CombinedEnsembleCritic(_EnsembleCritic):
    """Q ensemble, obs-keyed U (or V) ensemble and the combined ensemble, C = combined V."""

    advantage: ClassVar[bool]
    move_output = "move_combined"
    target_output = "target_combined"

    def _interleaved_tables(self) -> dict[str, EnsembleTables]:
        # The combined ensemble is fed at exactly the (key, t) the Q ensemble just updated.
        tables = {}
        domain = self._domain
        for policy in ("move", "target"):
            q, combined = EnsembleTables.zeros_interleaved(
                2, domain.rovers, self._keys(policy), domain.steps
            )
            tables[f"{policy}_q"] = q
            tables[f"{policy}_combined"] = combined
        return tables

    def train_and_score(
        self, trajectories: Trajectories, generation: int, split: Split | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        obs, moves, targets, rewards = _checked_arrays(trajectories, self._domain)
        noise, combined_noise, omega = self._weights()
        self._start_generation(generation)
        move_fitness, target_fitness = self._outputs(trajectories.episodes)
        obs_table = "v" if self.advantage else "u"
        arguments = (
            obs,
            moves,
            targets,
            rewards,
            self.lambda_for(generation),
            generation,
            self.advantage,
            *self._tables["move_q"].arrays(),
            *self._tables["target_q"].arrays(),
            *self._tables[obs_table].arrays(),
            *self._tables["move_combined"].arrays(),
            *self._tables["target_combined"].arrays(),
            noise,
            combined_noise,
            omega,
            self._domain.target_types,
            move_fitness,
            target_fitness,
        )
        run_pieces(split, [
            lambda rovers=rovers: train_combined_generation(*arguments, *rovers)
            for rovers in rover_ranges(split, self._domain.rovers)
        ])
        return move_fitness, target_fitness


_BIDI_TABLES = {
    "move_q": "move",
    "target_q": "target",
    "u": "obs",
    "move_combined": "move",
    "target_combined": "target",
}
_ADVANTAGE_TABLES = {("v" if name == "u" else name): keys for name, keys in _BIDI_TABLES.items()}


class BidiEnsTdLambda(_CombinedEnsembleCritic):
    name = "bidi_ens_td_lambda"
    advantage = False
    schedule = staticmethod(lambda_td_lambda)
    table_keys = _BIDI_TABLES


class BidiEnsTd0(_CombinedEnsembleCritic):
    name = "bidi_ens_td0"
    advantage = False
    schedule = staticmethod(lambda_td0)
    table_keys = _BIDI_TABLES


class BidiEnsTd1(_CombinedEnsembleCritic):
    name = "bidi_ens_td1"
    advantage = False
    schedule = staticmethod(lambda_td1)
    table_keys = _BIDI_TABLES


class SarsaEnsTdLambda(_SingleEnsembleCritic):
    name = "sarsa_ens_td_lambda"
    stepwise = False
    schedule = staticmethod(lambda_td_lambda)


class AdvEnsTdLambda(_CombinedEnsembleCritic):
    name = "adv_ens_td_lambda"
    advantage = True
    schedule = staticmethod(lambda_td_lambda)
    table_keys = _ADVANTAGE_TABLES


class StepwiseEns(_SingleEnsembleCritic):
    """Step-Wise Ensemble: no traces, so lambda_for is NaN."""

    name = "stepwise_ens"
    stepwise = True
