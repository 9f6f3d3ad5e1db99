"""A run's 8 fitness critics as functions over their tables (method §3 and §4).

The critics of one run are, for each of the 4 rovers, one critic of its moving policy (Q-type
keys obs * 5 + move, 400 of them) and one of its targeting policy (keys obs * 4 + target, 320),
plus any obs-keyed U/V tables (80 keys). Their state is plain data, :data:`CriticTables`: a
dict of numpy arrays in the layout the variant's kernels work on (critics/plain.py,
critics/ensemble.py; no_critic's is empty). Every function takes the variant's row of the
registry (critics/registry.py) and the run's parameters (common/parameters.py: the domain's
sizes and the critics' q, measurement variance and lambda constant).

:func:`train_and_score` updates the tables it is given in place (the kernels do, for speed): it
takes ownership of them, and a caller that needs the tables as they were keeps a copy
(:func:`copy_tables`) first. The tables' layout is critics/table_layouts.py's, which this module
names again: :func:`initial_tables` (its ``fresh_tables``), :func:`named_tables`, the checkpoint's
form of the tables (names and bytes that do not change), and :func:`tables_from_named`, which
reads it back.
"""

from __future__ import annotations

from types import ModuleType

import numpy as np

from bfc.common.parameters import Parameters
from bfc.common.trajectories import Trajectories
from bfc.coordinator.critics import ensemble, no_critic, plain
from bfc.coordinator.critics.registry import (
    COMBINED_ENSEMBLE,
    NO_CRITIC,
    PLAIN,
    SINGLE_ENSEMBLE,
    VariantSpec,
)
from bfc.coordinator.critics.table_layouts import (
    CriticTables,
    fresh_tables,
    named_tables,
    tables_from_named,
)
from bfc.coordinator.science.pieces import Split

#: Fresh tables of the variant, every entry at its initial value (the layout's).
initial_tables = fresh_tables

_FAMILIES: dict[str, ModuleType] = {
    PLAIN: plain, SINGLE_ENSEMBLE: ensemble, COMBINED_ENSEMBLE: ensemble, NO_CRITIC: no_critic,
}


def train_and_score(
    spec: VariantSpec, parameters: Parameters, tables: CriticTables,
    trajectories: Trajectories, generation: int, split: Split | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Train on the teams in episode order and score each right after its own update, in
    place in ``tables`` (which the call owns).

    Returns (move_fitness, target_fitness), each float64[E, 4]: the fitness of rover i's
    moving (targeting) policy in episode k is that critic's F of its (obs, move)
    ((obs, target)) trajectory, computed after teams 0..k have been trained on. ``split``:
    the ensembles' rover halves as independent pieces (science/pieces.py); same numbers.
    """
    if spec.kernel == PLAIN:
        return plain.train_and_score(spec, parameters, tables, trajectories, generation)
    if spec.kernel == NO_CRITIC:
        return no_critic.evaluate(spec, parameters, tables, trajectories)
    return ensemble.train_and_score(spec, parameters, tables, trajectories, generation, split)


def evaluate(spec: VariantSpec, parameters: Parameters, tables: CriticTables,
             trajectories: Trajectories) -> tuple[np.ndarray, np.ndarray]:
    """F of each rover's trajectories under ``tables``, training nothing (same shapes as
    :func:`train_and_score`)."""
    return _FAMILIES[spec.kernel].evaluate(spec, parameters, tables, trajectories)


def copy_tables(spec: VariantSpec, parameters: Parameters, tables: CriticTables) -> CriticTables:
    """Independent tables equal to ``tables`` (in the same layout, interleaving included)."""
    return tables_from_named(spec, parameters, named_tables(spec, parameters, tables))
