"""No fitness critic: every policy's fitness is its episode's team score G (method §4.4).

It has no tables: its tables are the empty dict."""

from __future__ import annotations

import numpy as np

from bfc.common.parameters import Parameters
from bfc.common.trajectories import Trajectories
from bfc.coordinator.critics.registry import VariantSpec


def fresh_tables(spec: VariantSpec, parameters: Parameters) -> dict[str, np.ndarray]:
    return {}


def evaluate(spec: VariantSpec, parameters: Parameters, tables: dict[str, np.ndarray],
             trajectories: Trajectories) -> tuple[np.ndarray, np.ndarray]:
    returns = trajectories.returns()
    fitness = np.repeat(returns[:, None], parameters.domain.rovers, axis=1)
    return fitness, fitness.copy()


def named_tables(spec: VariantSpec, parameters: Parameters,
                 tables: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {}


def tables_from_named(spec: VariantSpec, parameters: Parameters,
                      named: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    if named:
        raise ValueError("no_critic has no state to load")
    return {}
