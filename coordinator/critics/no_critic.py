"""No fitness critic: every policy's fitness is its episode's team score G (method §4.4).

It has no tables: its tables are the empty dict."""

from __future__ import annotations

import numpy as np

from bfc.common.parameters import Parameters
from bfc.common.trajectories import Trajectories
from bfc.coordinator.critics.registry import VariantSpec
from bfc.coordinator.critics.table_layouts import no_tables, no_tables_from_named

#: The layout's functions (critics/table_layouts.py), under this family's names.
fresh_tables = no_tables
named_tables = no_tables
tables_from_named = no_tables_from_named


def evaluate(spec: VariantSpec, parameters: Parameters, tables: dict[str, np.ndarray],
             trajectories: Trajectories) -> tuple[np.ndarray, np.ndarray]:
    returns = trajectories.returns()
    fitness = np.repeat(returns[:, None], parameters.domain.rovers, axis=1)
    return fitness, fitness.copy()
