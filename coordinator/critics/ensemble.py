"""The six ensemble (EEFCLT) critic variants of Table 1 (method §4.3, 4.4).

| CLI name              | tables                         | targets              | C(o, a)    |
|-----------------------|--------------------------------|----------------------|------------|
| `bidi_ens_td_lambda`  | Q-ens, U-ens, combined         | Q forward, U reverse | combined V |
| `bidi_ens_td0`        | same, TD(0) schedule           |                      |            |
| `bidi_ens_td1`        | same, TD(1) schedule           |                      |            |
| `sarsa_ens_td_lambda` | Q-ens                          | forward              | V          |
| `adv_ens_td_lambda`   | Q-ens, V-ens, combined (q - v) | both forward         | combined V |
| `stepwise_ens`        | ens                            | G at every step      | V          |

A run's ensemble critics are a dict of arrays: for each table (critic index = rover) its
``"name.aggregate"`` and ``"name.subs"`` (:class:`~bfc.coordinator.critics.ensemble_storage.
EnsembleTables`): "move" / "target" (single-ensemble variants) or "move_q", "target_q",
"move_combined", "target_combined" on (obs, action) keys (400 moving, 320 targeting), and for
the combined variants "u" (Bidirectional) or "v" (Advantage) on the 80 obs keys, one per rover,
shared by its two critics. Each Q ensemble is stored interleaved with its combined ensemble
(EnsembleTables.zeros_interleaved). A generation is one numba kernel call
(ensemble_generation_kernels); :func:`named_tables` names arrays "table.field"
(ensemble_storage.TABLE_FIELDS), the form a checkpoint stores. The functions take the variant's
row of the registry (critics/registry.py) and train the tables in place.
"""

from __future__ import annotations

import numpy as np

from bfc.common.constants import N_MOVES
from bfc.common.parameters import DomainParameters, Parameters
from bfc.common.trajectories import Trajectories
from bfc.coordinator.critics.ensemble_generation_kernels import (
    train_combined_generation,
    train_single_generation,
)
from bfc.coordinator.critics.ensemble_update_kernels import evaluate_kernel
from bfc.coordinator.critics.registry import SINGLE_ENSEMBLE, VariantSpec
from bfc.coordinator.critics.table_layouts import (
    ensemble_tables_from_named,
    fresh_ensemble_tables,
    named_ensemble_tables,
    table_keys,
    tables_of,
)
from bfc.coordinator.science.pieces import Split, rover_ranges, run_pieces

#: The layout's functions (critics/table_layouts.py), under this family's names.
fresh_tables = fresh_ensemble_tables
named_tables = named_ensemble_tables
tables_from_named = ensemble_tables_from_named


def _checked_arrays(trajectories: Trajectories, domain: DomainParameters) -> tuple[np.ndarray, ...]:
    """(obs, moves, targets, rewards) of full-length episodes, validated for the kernels
    (Trajectories.validate), which index tables with these values unchecked."""
    checked = trajectories.validate(steps=domain.steps, domain=domain)
    return checked.obs, checked.moves, checked.targets, checked.rewards


def outputs_of(spec: VariantSpec) -> tuple[str, str]:
    """The moving and the targeting table whose V is C(o, a)."""
    if spec.kernel == SINGLE_ENSEMBLE:
        return "move", "target"
    return "move_combined", "target_combined"


def _start_generation(tables: dict[str, np.ndarray], spec: VariantSpec, generation: int) -> None:
    """Refuse a clock that runs backwards, which would make q (g - g_last) negative."""
    if generation < 0:
        raise ValueError(f"generation must be >= 0, got {generation}")
    latest = max(tables_of(tables, name).last_generation() for name in table_keys(spec))
    if generation < latest:
        raise ValueError(f"generation {generation} precedes the last one trained ({latest})")


def _weights(parameters: Parameters) -> tuple[float, float, float]:
    """(q, the combined ensemble's q, omega = 1 / measurement variance) for the kernels."""
    critic = parameters.critic
    return (float(critic.process_noise), float(critic.combined_process_noise),
            1.0 / critic.measurement_variance)


def train_and_score(
    spec: VariantSpec, parameters: Parameters, tables: dict[str, np.ndarray],
    trajectories: Trajectories, generation: int, split: Split | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Train ``tables`` in place on the teams in order, scoring each after its own update;
    ``split`` runs the rovers' halves as independent pieces (science/pieces.py)."""
    domain = parameters.domain
    obs, moves, targets, rewards = _checked_arrays(trajectories, domain)
    noise, combined_noise, omega = _weights(parameters)
    _start_generation(tables, spec, generation)
    move_fitness = np.zeros((trajectories.episodes, domain.rovers))
    target_fitness = np.zeros((trajectories.episodes, domain.rovers))
    head = (obs, moves, targets, rewards, spec.lambda_for(generation, parameters), generation)
    tail = (domain.target_types, move_fitness, target_fitness)
    if spec.kernel == SINGLE_ENSEMBLE:
        kernel = train_single_generation
        arguments = (*head, spec.stepwise, *tables_of(tables, "move").arrays(),
                     *tables_of(tables, "target").arrays(), noise, omega, *tail)
    else:
        kernel = train_combined_generation
        arguments = (*head, spec.advantage,
                     *tables_of(tables, "move_q").arrays(),
                     *tables_of(tables, "target_q").arrays(),
                     *tables_of(tables, "v" if spec.advantage else "u").arrays(),
                     *tables_of(tables, "move_combined").arrays(),
                     *tables_of(tables, "target_combined").arrays(),
                     noise, combined_noise, omega, *tail)
    run_pieces(split, [
        lambda rovers=rovers: kernel(*arguments, *rovers)
        for rovers in rover_ranges(split, domain.rovers)
    ])
    return move_fitness, target_fitness


def evaluate(spec: VariantSpec, parameters: Parameters, tables: dict[str, np.ndarray],
             trajectories: Trajectories) -> tuple[np.ndarray, np.ndarray]:
    """F of each rover's trajectories under ``tables``, training nothing."""
    domain = parameters.domain
    obs, moves, targets, _ = _checked_arrays(trajectories, domain)
    move_fitness = np.zeros((trajectories.episodes, domain.rovers))
    target_fitness = np.zeros((trajectories.episodes, domain.rovers))
    move_output, target_output = outputs_of(spec)
    evaluate_kernel(obs, moves, N_MOVES, tables[f"{move_output}.aggregate"], move_fitness)
    evaluate_kernel(obs, targets, domain.target_types, tables[f"{target_output}.aggregate"],
                    target_fitness)
    return move_fitness, target_fitness
