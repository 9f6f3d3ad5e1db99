"""Slow reference of the non-ensemble critics, transcribed from method §3, 4.1, 4.2, 4.5 and 4.6.

Plain Python: dicts keyed by (obs, action) or obs, float arithmetic, no numba and no laziness.
Process noise is applied eagerly: when a generation starts, every finite variance of every key
grows by q per generation elapsed (the fast code defers this to the key's next visit).
Used only by tests, to check coordinator/critics/plain.py.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from bfc.common.parameters import DEFAULT_PARAMETERS, Parameters
from bfc.common.trajectories import Trajectories

Q_NOISE = 0.001  # method §4: process noise per generation
N_OBS = 80
N_ROVERS = 4
N_ACTIONS = {"move": 5, "target": 4}


def spec_lambda(generation: int, constant: float = 10000.0) -> float:
    """method §4.6 TD(lambda): lambda_0 = 1, lambda_g = 10000 / (10000 + g) (c / (c + g))."""
    return 1.0 if generation == 0 else constant / (constant + generation)


def forward_returns(rewards: list[float], next_values: list[float], lam: float) -> list[float]:
    """method §4.1: z_{T-1} = r_{T-1}; z_t = r_t + (1 - lam) v_{t+1} + lam z_{t+1}.

    next_values[t] is v_{t+1}.
    """
    steps = len(rewards)
    z = [0.0] * steps
    z[steps - 1] = rewards[steps - 1]
    for t in reversed(range(steps - 1)):
        z[t] = rewards[t] + (1 - lam) * next_values[t] + lam * z[t + 1]
    return z


def reverse_returns(rewards: list[float], previous_values: list[float], lam: float) -> list[float]:
    """method §4.1: z_0 = 0; z_t = r_{t-1} + (1 - lam) u_{t-1} + lam z_{t-1}.

    previous_values[t] is u_{t-1}.
    """
    steps = len(rewards)
    z = [0.0] * steps
    for t in range(1, steps):
        z[t] = rewards[t - 1] + (1 - lam) * previous_values[t] + lam * z[t - 1]
    return z


class DictTable:
    """One critic's table: value and variance per key (method §4.2 / 4.5)."""

    def __init__(self, keys: list, initial_variance: float, measurement: float = 1.0) -> None:
        self.value = {key: 0.0 for key in keys}
        self.variance = {key: initial_variance for key in keys}
        self.measurement = measurement  # variance of one measurement (1 in docs/method.md)

    def decay(self, amount: float) -> None:
        """Eager process noise: every finite variance grows by ``amount``."""
        for key, p in self.variance.items():
            if p != math.inf:
                self.variance[key] = p + amount

    def gains(self, keys: list) -> dict:
        """method §4.2: per key, one measurement (variance 1, or r) per occurrence, in step order;
        every occurrence uses the gain of the key's last occurrence. Returns {key: (k*, m)}."""
        result = {}
        r = self.measurement
        for key in dict.fromkeys(keys):  # distinct keys, first-occurrence order
            m = keys.count(key)
            p = self.variance[key]
            for _ in range(m):
                if p == math.inf:
                    gain, p = 1.0, r
                else:
                    gain = p / (p + r)
                    p = (1 - gain) * p
            self.variance[key] = p
            result[key] = (gain, m)
        return result


class ReferencePlainCritic:
    """The 8 critics of a run for variant stepwise, sarsa_td_lambda, bidi_td_lambda, trajwise
    or trajwise_kalman."""

    def __init__(self, variant: str, lambda_for: Callable[[int], float] | None = None,
                 parameters: Parameters = DEFAULT_PARAMETERS) -> None:
        assert variant in (
            "stepwise", "sarsa_td_lambda", "bidi_td_lambda", "trajwise", "trajwise_kalman"
        )
        domain, critic = parameters.domain, parameters.critic
        self.variant = variant
        constant = critic.lambda_constant
        self.lambda_for = lambda_for or (lambda generation: spec_lambda(generation, constant))
        self.clock = 0
        self.rovers = domain.rovers
        self.measurement = critic.measurement_variance
        initial_variance = 1.0 if variant == "trajwise_kalman" else math.inf
        # method §4.5 uses q / 100 per generation (100 = steps); the others q.
        q = critic.process_noise
        self.noise = q / domain.steps if variant.startswith("trajwise") else q
        self.actions = {"move": 5, "target": domain.target_types}
        self.q: dict[tuple[str, int], DictTable] = {}
        self.u: dict[tuple[str, int], DictTable] = {}
        n_obs, r = domain.observations, self.measurement
        for kind, n_actions in self.actions.items():
            pairs = [(o, a) for o in range(n_obs) for a in range(n_actions)]
            for rover in range(self.rovers):
                self.q[kind, rover] = DictTable(pairs, initial_variance, r)
                if variant == "bidi_td_lambda":
                    self.u[kind, rover] = DictTable(list(range(n_obs)), initial_variance, r)

    def _step_values(self, kind: str, rover: int, pairs: list) -> list[float]:
        """C(o_t, a_t) of every step: Q, or Q + U for Bidirectional."""
        values = [self.q[kind, rover].value[pair] for pair in pairs]
        if self.variant == "bidi_td_lambda":
            u = self.u[kind, rover].value
            values = [v + u[pair[0]] for v, pair in zip(values, pairs, strict=True)]
        return values

    def _train_one(self, kind: str, rover: int, pairs: list, rewards: list[float], lam: float):
        table = self.q[kind, rover]
        score = sum(rewards)
        steps = len(pairs)
        if self.variant == "stepwise":
            old = dict(table.value)
            for key, (gain, m) in table.gains(pairs).items():
                table.value[key] = old[key] + m * gain * (score - old[key])
        elif self.variant == "trajwise":
            self._train_trajwise(table, pairs, score)
        elif self.variant == "trajwise_kalman":
            error = score - sum(table.value[pair] for pair in pairs) / steps
            h = {key: pairs.count(key) / steps for key in dict.fromkeys(pairs)}
            s = self.measurement + sum(h[key] ** 2 * table.variance[key] for key in h)
            for key in h:
                p = table.variance[key]
                table.value[key] += error * h[key] * p / s
                table.variance[key] = p * (1 - h[key] ** 2 * p / s)
        else:
            # Targets first, from the values before this trajectory (method §4.1).
            next_values = [table.value[pairs[t + 1]] for t in range(steps - 1)] + [0.0]
            z = forward_returns(rewards, next_values, lam)
            gains = table.gains(pairs)
            for t, pair in enumerate(pairs):
                table.value[pair] += gains[pair][0] * (z[t] - table.value[pair])
            if self.variant == "bidi_td_lambda":
                u_table = self.u[kind, rover]
                obs = [pair[0] for pair in pairs]
                previous = [0.0] + [u_table.value[obs[t - 1]] for t in range(1, steps)]
                z = reverse_returns(rewards, previous, lam)
                gains = u_table.gains(obs)
                for t, o in enumerate(obs):
                    u_table.value[o] += gains[o][0] * (z[t] - u_table.value[o])

    def _train_trajwise(self, table: DictTable, pairs: list, score: float) -> None:
        """method §4.5 ``trajwise``, line by line (the noise step was done eagerly)."""
        steps = len(pairs)
        error = score - sum(table.value[pair] for pair in pairs) / steps  # F before the update
        h = {key: pairs.count(key) / steps for key in dict.fromkeys(pairs)}  # distinct keys
        unseen = [key for key in h if table.variance[key] == math.inf]
        if unseen:
            n = len(unseen)
            noise_sum = self.measurement + sum(
                h[y] ** 2 * table.variance[y] for y in h if y not in unseen
            )
            for key in unseen:
                table.value[key] += error / (h[key] * n)
                table.variance[key] = noise_sum / (h[key] ** 2 * n)
            return
        p = {key: table.variance[key] for key in h}  # after the noise step
        s = self.measurement + sum(h[y] ** 2 * p[y] for y in h)
        for key in h:
            table.value[key] += error * h[key] * p[key] / s
        # The chained rule: r starts at p of the key whose first occurrence is the latest
        # (the last of h, which is in first-occurrence order); then in step order, with p_x the
        # prior of S.
        r = p[list(h)[-1]]
        for key in pairs:
            r = r * (1 - h[key] ** 2 * p[key] / s)
            table.variance[key] = r

    def train_and_score(
        self, trajectories: Trajectories, generation: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """method §3: teams in order; each team's F right after its own update."""
        for table in [*self.q.values(), *self.u.values()]:
            table.decay(self.noise * (generation - self.clock))
        self.clock = generation
        lam = self.lambda_for(generation)
        return self._run(trajectories, lam, train=True)

    def evaluate(self, trajectories: Trajectories) -> tuple[np.ndarray, np.ndarray]:
        return self._run(trajectories, math.nan, train=False)

    def _run(self, trajectories: Trajectories, lam: float, train: bool):
        episodes, _, steps = trajectories.obs.shape
        fitness = {kind: np.zeros((episodes, self.rovers)) for kind in self.actions}
        actions = {"move": trajectories.moves, "target": trajectories.targets}
        for k in range(episodes):
            rewards = [float(r) for r in trajectories.rewards[k]]
            for kind in self.actions:
                for rover in range(self.rovers):
                    pairs = [
                        (int(trajectories.obs[k, rover, t]), int(actions[kind][k, rover, t]))
                        for t in range(steps)
                    ]
                    if train:
                        self._train_one(kind, rover, pairs, rewards, lam)
                    fitness[kind][k, rover] = sum(self._step_values(kind, rover, pairs)) / steps
        return fitness["move"], fitness["target"]

    def dense_tables(self) -> dict[str, np.ndarray]:
        """Values and (eagerly decayed) variances in the fast code's layout and names."""
        out = {}
        tables = [(kind, self.q) for kind in self.actions]
        if self.variant == "bidi_td_lambda":
            tables += [(f"{kind}_u", self.u) for kind in self.actions]
        for prefix, source in tables:
            kind = prefix.removesuffix("_u")
            for field in ("value", "variance"):
                rows = [
                    list(getattr(source[kind, r], field).values()) for r in range(self.rovers)
                ]
                out[f"{prefix}_{field}"] = np.array(rows, dtype=np.float64)
        return out
