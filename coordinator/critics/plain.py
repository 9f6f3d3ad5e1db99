"""The non-ensemble fitness critics: Step-Wise, SARSA TD(lambda), Bidirectional TD(lambda),
Trajectory-Wise as the authors ran it and Trajectory-Wise Kalman, the same critic done right
(not a paper row) (method §4.2, 4.4, 4.5, 4.6; training order of method §3).

Each class holds the 8 critics of one run (the kernels and their memory layout are in
coordinator/critics/tables.py). :meth:`PlainTableCritic.state` names their tables:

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
Trajectory arrays must be uint8 (coordinator/critics/base.py, common/trajectories.py); any T >= 1
is accepted, F being the mean over the T steps. The sizes above are docs/method.md's; the critic's
parameters (common/parameters.py) give R rovers, O observations and K target types:
[R, O * 5], [R, O * K] and [R, O].
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np

from bfc.common.parameters import DEFAULT_PARAMETERS, DomainParameters, Parameters
from bfc.common.trajectories import Trajectories
from bfc.coordinator.critics.base import FitnessCritic
from bfc.coordinator.critics.plain_kernels import (
    BIDIRECTIONAL,
    LAST,
    N_FIELDS,
    SARSA,
    STEPWISE,
    TRAJWISE,
    TRAJWISE_KALMAN,
    VALUE,
    VARIANCE,
    evaluate_generation,
    train_generation,
)
from bfc.coordinator.critics.schedules import lambda_td_lambda
from bfc.coordinator.science.pieces import Split

#: Named tables of state() -> record field.
_FIELDS = {"value": VALUE, "variance": VARIANCE, "last_generation": LAST}


def trajectory_arrays(
    trajectories: Trajectories, domain: DomainParameters | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(obs, moves, targets, rewards), validated for the kernels (Trajectories.validate):
    the kernels index tables without bounds checks. Any T >= 1 (the worked examples are
    short). Raises ValueError otherwise."""
    checked = trajectories.validate(domain=domain)
    return checked.obs, checked.moves, checked.targets, checked.rewards


class PlainTableCritic(FitnessCritic):
    """Shared bookkeeping of the table critics; a subclass states only its variant's maths.

    The kernels work on one array of records float64[N, 4] holding every table (see
    coordinator/critics/tables.py); :meth:`state` names its parts as in the module docstring.
    """

    #: Kernel variant code (coordinator/critics/tables.py).
    variant: ClassVar[int]
    #: Whether the critics have a U table (C = Q + U).
    with_u: ClassVar[bool] = False
    #: Initial variance of every key.
    initial_variance: ClassVar[float] = math.inf
    #: Whether q is per step (q / T per generation, the Trajectory-Wise variants, method §4.5).
    noise_per_step: ClassVar[bool] = False

    def __init__(self, parameters: Parameters = DEFAULT_PARAMETERS) -> None:
        super().__init__(parameters)
        domain = self.parameters.domain
        critic = self.parameters.critic
        #: q per generation passed to the kernel
        self.process_noise = (
            critic.process_noise / domain.steps if self.noise_per_step else critic.process_noise
        )
        self._u_offset = domain.populations * domain.move_keys
        self._records = self._fresh()
        self._latest_generation = 0

    def _fresh(self) -> np.ndarray:
        """Records float64[N, 4] at their initial values (value 0, variance, last 0)."""
        domain = self.parameters.domain
        n_keys = self._u_offset + (domain.rovers * domain.observations if self.with_u else 0)
        records = np.zeros((n_keys, N_FIELDS), np.float64)
        records[:, VARIANCE] = self.initial_variance
        return records

    def _named_parts(self) -> dict[str, np.ndarray]:
        """The [4, K] parts of the records named by :meth:`state` (float64 views)."""
        domain = self.parameters.domain
        rovers, u_offset = domain.rovers, self._u_offset
        q_tables = self._records[:u_offset].reshape(domain.populations, domain.move_keys, N_FIELDS)
        u_tables = self._records[u_offset:].reshape(rovers, -1, N_FIELDS)
        parts = {}
        for field, code in _FIELDS.items():
            parts[f"move_{field}"] = q_tables[:rovers, :, code]
            parts[f"target_{field}"] = q_tables[rovers:, : domain.target_keys, code]
            if self.with_u:
                parts[f"u_{field}"] = u_tables[:, :, code]
        return parts

    def train_and_score(
        self, trajectories: Trajectories, generation: int, split: Split | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        if generation < self._latest_generation:
            # Lazy decay needs a clock that never runs backwards.
            raise ValueError(
                f"generation {generation} precedes the last trained one, {self._latest_generation}"
            )
        domain = self.parameters.domain
        obs, moves, targets, rewards = trajectory_arrays(trajectories, domain)
        move_fitness = np.empty((obs.shape[0], domain.rovers), np.float64)
        target_fitness = np.empty_like(move_fitness)
        lam = self.lambda_for(generation)
        train_generation(
            self.variant,
            obs,
            moves,
            targets,
            rewards,
            0.0 if math.isnan(lam) else lam,  # untraced variants do not read it
            int(generation),
            self.process_noise,
            float(self.parameters.critic.measurement_variance),
            domain.observations,
            domain.target_types,
            self._records,
            move_fitness,
            target_fitness,
        )
        self._latest_generation = int(generation)
        return move_fitness, target_fitness

    def evaluate(self, trajectories: Trajectories) -> tuple[np.ndarray, np.ndarray]:
        domain = self.parameters.domain
        obs, moves, targets, _ = trajectory_arrays(trajectories, domain)
        move_fitness = np.empty((obs.shape[0], domain.rovers), np.float64)
        target_fitness = np.empty_like(move_fitness)
        evaluate_generation(
            obs, moves, targets, self._records, self.with_u, domain.observations,
            domain.target_types, move_fitness, target_fitness,
        )
        return move_fitness, target_fitness

    def state(self) -> dict[str, np.ndarray]:
        return {
            name: np.array(
                part, np.int64 if name.endswith("_generation") else np.float64, order="C"
            )
            for name, part in self._named_parts().items()
        }

    def load_state(self, state: dict[str, np.ndarray]) -> None:
        parts = self._named_parts()
        if set(state) != set(parts):
            raise ValueError(f"{self.name} state needs tables {sorted(parts)}, got {sorted(state)}")
        for name, part in parts.items():
            array = np.asarray(state[name])
            dtype = np.dtype(np.int64 if name.endswith("_generation") else np.float64)
            if array.shape != part.shape or array.dtype != dtype:
                raise ValueError(
                    f"{self.name} table {name} must be {dtype}{list(part.shape)}, "
                    f"got {array.dtype}{list(array.shape)}"
                )
        # Validated in full first, so a bad state leaves the critic untouched.
        self._records = self._fresh()
        for name, part in self._named_parts().items():
            part[...] = state[name]  # int64 generations < 2**53 are exact in float64
        self._latest_generation = int(self._records[:, LAST].max())


class StepWise(PlainTableCritic):
    """Step-Wise: every step's value regresses to the episode's G (method §4.2, 4.4)."""

    name = "stepwise"
    variant = STEPWISE


class SarsaTdLambda(PlainTableCritic):
    """SARSA TD(lambda): Q on (obs, action) with forward lambda-returns bootstrapping on the
    next (obs, action) actually taken (method §4.1, 4.2, 4.4)."""

    name = "sarsa_td_lambda"
    variant = SARSA

    def lambda_for(self, generation: int) -> float:
        return lambda_td_lambda(generation, self.parameters.critic.lambda_constant)


class BidirectionalTdLambda(PlainTableCritic):
    """Bidirectional TD(lambda): Q with forward targets plus U on obs with reverse targets,
    C = Q + U (method §4.1, 4.2, 4.4).

    U is trained with *reverse* targets as the paper describes; the code behind the published
    1.3 used forward targets by mistake (method §4.4).
    """

    name = "bidi_td_lambda"
    variant = BIDIRECTIONAL
    with_u = True

    def lambda_for(self, generation: int) -> float:
        return lambda_td_lambda(generation, self.parameters.critic.lambda_constant)


class TrajectoryWise(PlainTableCritic):
    """Trajectory-Wise as the authors' published run did it (method §4.5): variances start at +inf;
    a trajectory with unseen keys teaches only those, by e / (h_x n), so that F lands on G;
    otherwise a Kalman value step followed by the original's chained variance rule, the bug
    that stops it learning."""

    name = "trajwise"
    variant = TRAJWISE
    # method §4.5: q / 100 per generation (100 = steps per episode).
    noise_per_step = True


class TrajectoryWiseKalman(PlainTableCritic):
    """Trajectory-Wise done right, not a paper row: one correct Kalman step per trajectory for
    the measurement G, variances starting at 1 (method §4.5)."""

    name = "trajwise_kalman"
    variant = TRAJWISE_KALMAN
    initial_variance = 1.0
    # method §4.5: q / 100 per generation (100 = steps per episode).
    noise_per_step = True
