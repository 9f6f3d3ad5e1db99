"""A test's handle on one run's critics: the registry row, the parameters and the tables.

The critics are functions over their tables (coordinator/critics/critic_tables.py); the tests
of their maths train one set of tables step by step, so this holds the three together and
calls the functions. ``lambda_for`` may be replaced, to train with another trace factor (a
registry row whose schedule returns it)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from bfc.common.parameters import DEFAULT_PARAMETERS, Parameters
from bfc.common.trajectories import Trajectories
from bfc.coordinator.critics import critic_tables, ensemble, plain, variant
from bfc.coordinator.critics.ensemble_storage import EnsembleTables


class CriticHandle:
    def __init__(self, name: str, parameters: Parameters = DEFAULT_PARAMETERS) -> None:
        self.spec = variant(name)
        self.name = name
        self.parameters = parameters
        self.tables_now = critic_tables.initial_tables(self.spec, parameters)
        self.lambda_for: Callable[[int], float] = (
            lambda generation: self.spec.lambda_for(generation, self.parameters))

    def _row(self):
        if self.spec.schedule is None:
            return self.spec
        return dataclasses.replace(self.spec, schedule=lambda g, c: self.lambda_for(g))

    def train_and_score(self, trajectories: Trajectories, generation: int,
                        split=None) -> tuple[np.ndarray, np.ndarray]:
        return critic_tables.train_and_score(self._row(), self.parameters, self.tables_now,
                                             trajectories, generation, split)

    def evaluate(self, trajectories: Trajectories) -> tuple[np.ndarray, np.ndarray]:
        return critic_tables.evaluate(self.spec, self.parameters, self.tables_now, trajectories)

    def state(self) -> dict[str, np.ndarray]:
        return critic_tables.named_tables(self.spec, self.parameters, self.tables_now)

    def load_state(self, named: dict[str, np.ndarray]) -> None:
        self.tables_now = critic_tables.tables_from_named(self.spec, self.parameters, named)

    def tables(self, name: str) -> EnsembleTables:
        return ensemble.tables_of(self.tables_now, name)

    @property
    def table_keys(self) -> dict[str, str]:
        return ensemble.table_keys(self.spec)

    @property
    def move_output(self) -> str:
        return ensemble.outputs_of(self.spec)[0]

    @property
    def target_output(self) -> str:
        return ensemble.outputs_of(self.spec)[1]

    @property
    def process_noise(self) -> float:
        return plain.process_noise(self.spec, self.parameters)


def create_critic(name: str, parameters: Parameters = DEFAULT_PARAMETERS) -> CriticHandle:
    return CriticHandle(name, parameters)
