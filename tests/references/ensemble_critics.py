"""Slow reference of the six ensemble critics: method §3, 4.1, 4.3, 4.4 and 4.6 transcribed.

Plain Python: dicts keyed by table key, one object per critic (8 per run, each with its own
tables, including its own U or V ensemble), loops in the order docs/method.md §4.3 states
them, and no numba, numpy or laziness. It is the arbiter of coordinator/critics/ensemble*.py.

Eager instead of lazy decay
---------------------------
method §4.3 step 1 decays W of key x to W' = 1 / (1/W + q (g - g_last)) and records the factor
W'/W in M; step 2 applies to a sub-entry, when it is next touched, every factor recorded since
it was last touched: exp(M - mu_j) is the product of those factors, since M - mu_j is the sum
of their logs. Here, instead, step 1 multiplies every w_j of x by W'/W at once, so every stored
w_j is always current (as of its key's last update) and step 2 has nothing to do. The two are
the same numbers:

- a factor is recorded only at a decay of x, and the eager scheme applies the same factor to
  every w_j at that same moment; a sub-entry's lazy weight w_j exp(M - mu_j) is its weight at
  its last touch times all factors since, which is exactly its eager weight;
- W, V and every v_j are computed by identical formulas from identical inputs in both
  schemes (decay scales all the weights of a key alike, so it never moves V or a v_j);
- reading a weight (the combined ensemble's omega) is the lazy w_j exp(M - mu_j) or the eager
  w_j: the same number again.

They differ only in rounding (a product of factors against exp of a sum of logs; the fast
code also writes step 1 as W / (1 + q dt W) and -log1p(q dt W)), hence the tests' 1e-12.

Also transcribed: a decay with g = g_last is skipped (its factor is 1: q (g - g_last) = 0);
an ensemble whose W - w_j + w_j' is 0 (replacement with omega = 0 and no other weight) gets
V = 0 and W = 0, as the fast code documents.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from bfc.common.parameters import DEFAULT_PARAMETERS, Parameters
from bfc.common.trajectories import Trajectories

Q = 0.001  # process noise per generation (method §4)
STEPS = 100
ROVERS = 4
N_MOVES = 5
N_TARGET_TYPES = 4

#: variant -> (kind, lambda schedule); kind in sarsa, stepwise, bidi, advantage (method §4.4).
VARIANTS = {
    "bidi_ens_td_lambda": ("bidi", "td_lambda"),
    "bidi_ens_td0": ("bidi", "td0"),
    "bidi_ens_td1": ("bidi", "td1"),
    "sarsa_ens_td_lambda": ("sarsa", "td_lambda"),
    "adv_ens_td_lambda": ("advantage", "td_lambda"),
    "stepwise_ens": ("stepwise", None),
}


def trace_factor(schedule: str | None, generation: int, constant: float = 10000.0) -> float:
    """lambda_g of method §4.6."""
    if schedule is None:
        return float("nan")
    if schedule == "td1":
        return 1.0
    if generation == 0:
        return 1.0
    if schedule == "td0":
        return 0.0
    return constant / (constant + generation)


def forward_returns(rewards: list[float], next_values: list[float], lam: float) -> list[float]:
    """z_99 = r_99; z_t = r_t + (1 - lam) v_{t+1} + lam z_{t+1}; next_values[t] = v_{t+1}."""
    z = [0.0] * len(rewards)
    z[-1] = rewards[-1]
    for t in range(len(rewards) - 2, -1, -1):
        z[t] = rewards[t] + (1.0 - lam) * next_values[t] + lam * z[t + 1]
    return z


def reverse_returns(rewards: list[float], previous_values: list[float], lam: float) -> list[float]:
    """z_0 = 0; z_t = r_{t-1} + (1 - lam) u_{t-1} + lam z_{t-1}; previous_values[t] = u_{t-1}."""
    z = [0.0] * len(rewards)
    for t in range(1, len(rewards)):
        z[t] = rewards[t - 1] + (1.0 - lam) * previous_values[t] + lam * z[t - 1]
    return z


@dataclass
class EagerEnsemble:
    """One critic's EEFCLT ensemble (method §4.3) with eager decay. Absent entries are 0."""

    value: dict[int, float] = field(default_factory=dict)
    weight: dict[int, float] = field(default_factory=dict)
    last_generation: dict[int, int] = field(default_factory=dict)
    sub_value: dict[int, dict[int, float]] = field(default_factory=dict)
    sub_weight: dict[int, dict[int, float]] = field(default_factory=dict)
    noise: float = Q  #: q of this ensemble (method §4.3)
    steps: int = STEPS  #: sub-critics per key

    def V(self, key: int) -> float:
        return self.value.get(key, 0.0)

    def v(self, key: int, j: int) -> float:
        return self.sub_value.get(key, {}).get(j, 0.0)

    def w(self, key: int, j: int) -> float:
        return self.sub_weight.get(key, {}).get(j, 0.0)

    def update(
        self, key: int, j: int, z: float, omega: float, replace: bool, generation: int
    ) -> None:
        """Update sub-critic j of key with target z and weight omega (method §4.3 steps 1-4)."""
        V = self.value.get(key, 0.0)
        W = self.weight.get(key, 0.0)
        g_last = self.last_generation.get(key, 0)
        values = self.sub_value.setdefault(key, {})
        weights = self.sub_weight.setdefault(key, {})
        # 1. decay, applied at once to W and to every sub-weight of the key (module docstring)
        if W > 0 and generation != g_last:
            W_decayed = 1.0 / (1.0 / W + self.noise * (generation - g_last))
            factor = W_decayed / W
            for i in weights:
                weights[i] *= factor
            W = W_decayed
        # 2. nothing to catch up: every w_j is current
        v_j = values.get(j, 0.0)
        w_j = weights.get(j, 0.0)
        # 3.
        if replace:
            v_new, w_new = z, omega
        else:
            w_new = w_j + omega
            v_new = (w_j * v_j + omega * z) / w_new
        # 4.
        W_new = W - w_j + w_new
        if W_new > 0:
            V = (V * W - v_j * w_j + v_new * w_new) / W_new
        else:
            V, W_new = 0.0, 0.0
        values[j] = v_new
        weights[j] = w_new
        self.value[key] = V
        self.weight[key] = W_new
        self.last_generation[key] = generation

    def dense(self, n_keys: int) -> dict[str, np.ndarray]:
        """value, weight float64[K]; sub_value, sub_weight float64[K, 100 (steps)]."""
        out = {
            "value": np.zeros(n_keys),
            "weight": np.zeros(n_keys),
            "sub_value": np.zeros((n_keys, self.steps)),
            "sub_weight": np.zeros((n_keys, self.steps)),
        }
        for key in self.value:
            out["value"][key] = self.value[key]
            out["weight"][key] = self.weight[key]
            for j in self.sub_value[key]:
                out["sub_value"][key, j] = self.sub_value[key][j]
                out["sub_weight"][key, j] = self.sub_weight[key][j]
        return out


class ReferencePolicyCritic:
    """The critic of one policy of one rover: its Q (or Step-Wise) ensemble, its own obs-keyed
    U or V ensemble and its combined ensemble (those two only for bidi / advantage)."""

    def __init__(self, kind: str, n_actions: int,
                 parameters: Parameters = DEFAULT_PARAMETERS) -> None:
        self.kind = kind
        self.n_actions = n_actions
        critic = parameters.critic
        self.steps = steps = parameters.domain.steps
        #: the weight omega of a Q, U or V update: 1 / measurement variance (1 in method §4.3)
        self.omega = 1.0 / critic.measurement_variance
        self.q = EagerEnsemble(noise=critic.process_noise, steps=steps)
        self.obs = EagerEnsemble(noise=critic.process_noise, steps=steps)
        self.combined = EagerEnsemble(noise=critic.combined_process_noise, steps=steps)

    def keys(self, observations: list[int], actions: list[int]) -> list[int]:
        return [o * self.n_actions + a for o, a in zip(observations, actions, strict=True)]

    def output(self) -> EagerEnsemble:
        """The ensemble whose V is C(o, a)."""
        return self.combined if self.kind in ("bidi", "advantage") else self.q

    def score(self, observations: list[int], actions: list[int]) -> float:
        """F = (1/100) sum_t C(o_t, a_t) (eq. 2)."""
        output = self.output()
        return sum(output.V(x) for x in self.keys(observations, actions)) / self.steps

    def train(
        self,
        observations: list[int],
        actions: list[int],
        rewards: list[float],
        lam: float,
        generation: int,
    ) -> None:
        x = self.keys(observations, actions)
        o = observations
        g = generation
        omega = self.omega
        STEPS = self.steps  # noqa: N806 (the module constant's name, for the transcription)
        if self.kind == "stepwise":
            score = sum(rewards)
            for t in range(STEPS):
                self.q.update(x[t], t, score, omega, False, g)
            return
        # method §4.1: every target from the tables as they are before this trajectory.
        q_next = [self.q.v(x[t + 1], t + 1) for t in range(STEPS - 1)] + [0.0]
        q_targets = forward_returns(rewards, q_next, lam)
        if self.kind == "sarsa":
            for t in range(STEPS):
                self.q.update(x[t], t, q_targets[t], omega, False, g)
            return
        if self.kind == "bidi":
            u_previous = [0.0] + [self.obs.v(o[t - 1], t - 1) for t in range(1, STEPS)]
            obs_targets = reverse_returns(rewards, u_previous, lam)
        else:
            v_next = [self.obs.v(o[t + 1], t + 1) for t in range(STEPS - 1)] + [0.0]
            obs_targets = forward_returns(rewards, v_next, lam)
        for t in range(STEPS):
            self.q.update(x[t], t, q_targets[t], omega, False, g)
        for t in range(STEPS):
            self.obs.update(o[t], t, obs_targets[t], omega, False, g)
        for t in range(STEPS):
            q_value, q_weight = self.q.v(x[t], t), self.q.w(x[t], t)
            obs_value, obs_weight = self.obs.v(o[t], t), self.obs.w(o[t], t)
            if self.kind == "bidi":
                z = q_value + obs_value
            else:
                z = q_value - obs_value
            if q_weight == 0 or obs_weight == 0:
                combined_weight = 0.0
            else:
                combined_weight = 1.0 / (1.0 / q_weight + 1.0 / obs_weight)
            self.combined.update(x[t], t, z, combined_weight, True, g)


class ReferenceEnsembleCritic:
    """The 8 critics of one run of ``variant`` (method §3's per-team order)."""

    def __init__(self, variant: str, parameters: Parameters = DEFAULT_PARAMETERS) -> None:
        self.kind, self.schedule = VARIANTS[variant]
        domain = parameters.domain
        self.rovers = domain.rovers
        self.lambda_constant = parameters.critic.lambda_constant
        self.critics = {
            (policy, rover): ReferencePolicyCritic(self.kind, n_actions, parameters)
            for policy, n_actions in (("move", N_MOVES), ("target", domain.target_types))
            for rover in range(self.rovers)
        }

    @staticmethod
    def _rover(trajectories: Trajectories, episode: int, rover: int, policy: str):
        observations = [int(v) for v in trajectories.obs[episode, rover]]
        chosen = trajectories.moves if policy == "move" else trajectories.targets
        return observations, [int(v) for v in chosen[episode, rover]]

    def train_and_score(
        self, trajectories: Trajectories, generation: int
    ) -> tuple[np.ndarray, np.ndarray]:
        lam = trace_factor(self.schedule, generation, self.lambda_constant)
        fitness = {
            policy: np.zeros((trajectories.episodes, self.rovers))
            for policy in ("move", "target")
        }
        for episode in range(trajectories.episodes):
            rewards = [float(r) for r in trajectories.rewards[episode]]
            for rover in range(self.rovers):
                for policy in ("move", "target"):
                    observations, actions = self._rover(trajectories, episode, rover, policy)
                    critic = self.critics[(policy, rover)]
                    critic.train(observations, actions, rewards, lam, generation)
                    fitness[policy][episode, rover] = critic.score(observations, actions)
        return fitness["move"], fitness["target"]

    def evaluate(self, trajectories: Trajectories) -> tuple[np.ndarray, np.ndarray]:
        fitness = {}
        for policy in ("move", "target"):
            out = np.zeros((trajectories.episodes, self.rovers))
            for episode in range(trajectories.episodes):
                for rover in range(self.rovers):
                    observations, actions = self._rover(trajectories, episode, rover, policy)
                    out[episode, rover] = self.critics[(policy, rover)].score(observations, actions)
            fitness[policy] = out
        return fitness["move"], fitness["target"]
