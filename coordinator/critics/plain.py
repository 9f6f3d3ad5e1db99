"""The non-ensemble fitness critics: Step-Wise, SARSA TD(lambda), Bidirectional TD(lambda),
Trajectory-Wise as the authors ran it and Trajectory-Wise Kalman, the same critic done right
(not a paper row) (method §4.2, 4.4, 4.5, 4.6; training order of method §3).

The tables of a run's 8 critics are one array of records, ``tables["records"]`` float64[N, 4]
(its layout is coordinator/critics/table_layouts.py's); the functions below take the variant's
row of the registry (critics/registry.py) and those tables, and train them in place.
:func:`named_tables` names their parts as a checkpoint stores them:

- ``move_value``, ``move_variance`` float64[4, 400] and ``move_last_generation`` int64[4, 400]:
  rover i's moving critic in row i, key obs * 5 + move;
- ``target_value``, ``target_variance`` float64[4, 320], ``target_last_generation`` int64[4, 320]:
  the targeting critics, key obs * 4 + target;
- Bidirectional only: ``u_value``, ``u_variance`` float64[4, 80], ``u_last_generation``
  int64[4, 80], key obs: row i is the U (reverse value) table of both critics of rover i. The
  moving and the targeting critic of a rover train their U on the same obs, rewards, lambda and
  generation, so their two U tables are identical at all times; they are stored and trained once.

Values start at 0; variances at +inf (method §4.2, and Trajectory-Wise) or 1 (Trajectory-Wise
Kalman, method §4.5);
last_generation at 0. All the arithmetic is in one numba kernel call per generation.
Trajectory arrays must be uint8 (common/trajectories.py); any T >= 1
is accepted, F being the mean over the T steps. The sizes above are docs/method.md's; the critic's
parameters (common/parameters.py) give R rovers, O observations and K target types:
[R, O * 5], [R, O * K] and [R, O].
"""

from __future__ import annotations

import math

import numpy as np

from bfc.common.parameters import DomainParameters, Parameters
from bfc.common.trajectories import Trajectories
from bfc.coordinator.critics.plain_kernels import evaluate_generation, train_generation
from bfc.coordinator.critics.registry import VariantSpec
from bfc.coordinator.critics.table_layouts import (
    LAST,
    RECORDS,
    fresh_plain_tables,
    named_plain_tables,
    plain_tables_from_named,
)

#: The layout's functions (critics/table_layouts.py), under this family's names.
fresh_tables = fresh_plain_tables
named_tables = named_plain_tables
tables_from_named = plain_tables_from_named


def trajectory_arrays(
    trajectories: Trajectories, domain: DomainParameters | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(obs, moves, targets, rewards), validated for the kernels (Trajectories.validate):
    the kernels index tables without bounds checks. Any T >= 1 (the worked examples are
    short). Raises ValueError otherwise."""
    checked = trajectories.validate(domain=domain)
    return checked.obs, checked.moves, checked.targets, checked.rewards


def process_noise(spec: VariantSpec, parameters: Parameters) -> float:
    """q per generation passed to the kernel (q / T for the Trajectory-Wise variants)."""
    noise = parameters.critic.process_noise
    return noise / parameters.domain.steps if spec.noise_per_step else noise


def train_and_score(
    spec: VariantSpec, parameters: Parameters, tables: dict[str, np.ndarray],
    trajectories: Trajectories, generation: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Train ``tables`` in place on the teams in order, scoring each after its own update."""
    records = tables[RECORDS]
    latest = int(records[:, LAST].max(initial=0.0))
    if generation < latest:
        # Lazy decay needs a clock that never runs backwards.
        raise ValueError(f"generation {generation} precedes the last trained one, {latest}")
    domain = parameters.domain
    obs, moves, targets, rewards = trajectory_arrays(trajectories, domain)
    move_fitness = np.empty((obs.shape[0], domain.rovers), np.float64)
    target_fitness = np.empty_like(move_fitness)
    lam = spec.lambda_for(generation, parameters)
    train_generation(
        spec.plain_code,
        obs,
        moves,
        targets,
        rewards,
        0.0 if math.isnan(lam) else lam,  # untraced variants do not read it
        int(generation),
        process_noise(spec, parameters),
        float(parameters.critic.measurement_variance),
        domain.observations,
        domain.target_types,
        records,
        move_fitness,
        target_fitness,
    )
    return move_fitness, target_fitness


def evaluate(spec: VariantSpec, parameters: Parameters, tables: dict[str, np.ndarray],
             trajectories: Trajectories) -> tuple[np.ndarray, np.ndarray]:
    """F of each rover's trajectories under ``tables``, training nothing."""
    domain = parameters.domain
    obs, moves, targets, _ = trajectory_arrays(trajectories, domain)
    move_fitness = np.empty((obs.shape[0], domain.rovers), np.float64)
    target_fitness = np.empty_like(move_fitness)
    evaluate_generation(
        obs, moves, targets, tables[RECORDS], spec.with_u, domain.observations,
        domain.target_types, move_fitness, target_fitness,
    )
    return move_fitness, target_fitness
