"""Tests of the ensemble (EEFCLT) critics, method §4.3 and §4.4.

Hand-worked examples with exact values, invariants on random runs, and property tests of all
six variants against the slow eager reference (tests/references/ensemble_critics.py).

Tolerance against the reference: 1e-12, relative with an absolute floor of 1e-12 (values are
O(1) to O(100)). The two differ only in rounding: a product of decay factors against exp of a
sum of logs, and an algebraically equal form of step 1; observed differences are about 1e-16.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import HealthCheck, given
from hypothesis import strategies as st

from bfc.common.constants import PROCESS_NOISE
from bfc.common.portable_math import exp_nonpositive, exp_nonpositive_into
from bfc.common.trajectories import Trajectories
from bfc.coordinator.critics import variant as variant_spec
from bfc.coordinator.critics import variant_names
from bfc.coordinator.critics.ensemble_storage import EnsembleTables
from bfc.coordinator.critics.ensemble_update_kernels import (
    SCRATCH_ROWS,
    update_trajectory,
)
from tests.critics.critic_handle import create_critic
from tests.references.ensemble_critics import (
    VARIANTS,
    EagerEnsemble,
    ReferenceEnsembleCritic,
)
from tests.support.examples import examples

ENSEMBLE_VARIANTS = list(VARIANTS)
RTOL = ATOL = 1e-12
SMALL = examples(15, suppress_health_check=[HealthCheck.too_slow])


def close(actual: object, expected: object, rtol: float = RTOL) -> None:
    np.testing.assert_allclose(actual, expected, rtol=rtol, atol=ATOL)


def constant_trajectories(rewards: list[list[int]]) -> Trajectories:
    """Every rover at obs 0 with move 0 and target 0 at every step; rewards per episode."""
    episodes = len(rewards)
    zeros = np.zeros((episodes, 4, 100), dtype=np.uint8)
    return Trajectories(zeros, zeros.copy(), zeros.copy(), np.array(rewards, dtype=np.uint8))


def random_trajectories(
    rng: np.random.Generator, episodes: int, n_obs: int, n_actions: int, reward_rate: float
) -> Trajectories:
    """Trajectories over a few observations and actions, so that keys repeat often."""
    shape = (episodes, 4, 100)
    observations = rng.choice(80, n_obs, replace=False)
    moves = rng.choice(5, min(n_actions, 5), replace=False)
    targets = rng.choice(4, min(n_actions, 4), replace=False)
    rewards = (rng.random((episodes, 100)) < reward_rate) * rng.integers(1, 3, (episodes, 100))
    return Trajectories(
        obs=rng.choice(observations, shape).astype(np.uint8),
        moves=rng.choice(moves, shape).astype(np.uint8),
        targets=rng.choice(targets, shape).astype(np.uint8),
        rewards=rewards.astype(np.uint8),
    )


# -- registry ----------------------------------------------------------------------------------

PAPER = {
    "bidi_ens_td_lambda": ("Bidirectional Ensemble TD(lambda)", (5.2, 0.23)),
    "bidi_ens_td0": ("Bidirectional Ensemble TD(0)", (0.7, 0.07)),
    "bidi_ens_td1": ("Bidirectional Ensemble TD(1)", (3.6, 0.22)),
    "sarsa_ens_td_lambda": ("SARSA Ensemble TD(lambda)", (3.8, 0.12)),
    "adv_ens_td_lambda": ("Advantage Ensemble TD(lambda)", (3.6, 0.29)),
    "stepwise_ens": ("Step-Wise Ensemble", (3.6, 0.16)),
}


@pytest.mark.parametrize("name", ENSEMBLE_VARIANTS)
def test_registered_with_table_1_row(name: str) -> None:
    assert name in variant_names()
    spec = variant_spec(name)
    assert (spec.paper_row, spec.paper_score) == PAPER[name]


def test_lambda_schedules() -> None:
    # method §4.6's "lambda_5999 = 0.625" is rounded: 10000 / 15999 = 0.62504.
    assert create_critic("bidi_ens_td_lambda").lambda_for(5999) == 10000 / 15999
    assert create_critic("sarsa_ens_td_lambda").lambda_for(0) == 1.0
    assert create_critic("adv_ens_td_lambda").lambda_for(10000) == 0.5
    assert [create_critic("bidi_ens_td0").lambda_for(g) for g in (0, 1, 7)] == [1.0, 0.0, 0.0]
    assert [create_critic("bidi_ens_td1").lambda_for(g) for g in (0, 1, 7)] == [1.0, 1.0, 1.0]
    assert math.isnan(create_critic("stepwise_ens").lambda_for(3))


# -- hand-worked examples ------------------------------------------------------------------------


def test_plain_update_with_decay_worked_example() -> None:
    # g = 0: sub-critic 0 gets z = 2, then sub-critic 1 gets z = 4 (plain, omega = 1):
    #   V = 2, W = 1; then V = (2*1 - 0 + 4*1) / (1 - 0 + 1) = 3, W = 2.
    # g = 3: sub-critic 0 gets z = 8.
    #   1. W' = 1 / (1/2 + 0.001*3) = 1/0.503 = 1000/503;  M = ln(W'/W) = ln(500/503)
    #   2. w_0 = 1 * exp(M) = 500/503
    #   3. v_0' = (500/503 * 2 + 8) / (500/503 + 1) = (1000 + 4024)/1003 = 5024/1003,
    #      w_0' = 1003/503
    #   4. V = (3 * 1000/503 - 2 * 500/503 + 5024/1003 * 1003/503)
    #          / (1000/503 - 500/503 + 1003/503) = 7024/1503,  W = 1503/503
    #   sub-critic 1 is untouched: v_1 = 4, w_1 caught up = 1 * exp(M) = 500/503,
    #   and indeed V = (1003/503 * 5024/1003 + 500/503 * 4) / (1503/503) = 7024/1503.
    tables = EnsembleTables.zeros(1, 3)
    scratch = np.empty((SCRATCH_ROWS, 100))
    key = 2
    update_trajectory(
        *tables.arrays(),
        0,
        np.array([key, key]),
        np.array([2.0, 4.0]),
        np.ones(2),
        False,
        0,
        PROCESS_NOISE,
        scratch,
    )
    close(tables.value[0, key], 3.0)
    update_trajectory(
        *tables.arrays(),
        0,
        np.array([key]),
        np.array([8.0]),
        np.ones(1),
        False,
        3,
        PROCESS_NOISE,
        scratch,
    )
    state = tables.to_state("t")
    close(state["t.value"][0, key], float(Fraction(7024, 1503)), rtol=1e-15)
    close(state["t.weight"][0, key], float(Fraction(1503, 503)), rtol=1e-15)
    close(state["t.log_decay"][0, key], math.log(500 / 503), rtol=1e-15)
    assert state["t.last_generation"][0, key] == 3
    close(state["t.sub_value"][0, key, :2], [5024 / 1003, 4.0], rtol=1e-15)
    close(tables.caught_up_sub_weights()[0, key, :2], [1003 / 503, 500 / 503], rtol=1e-15)
    assert state["t.sub_log_decay"][0, key, 1] == 0.0  # lazy: sub-critic 1 not caught up yet
    assert not state["t.value"][0, [0, 1]].any()

    reference = EagerEnsemble()
    for j, z in enumerate([2.0, 4.0]):
        reference.update(key, j, z, 1.0, False, 0)
    reference.update(key, 0, 8.0, 1.0, False, 3)
    close(reference.V(key), 7024 / 1503, rtol=1e-15)
    close(reference.w(key, 1), 500 / 503, rtol=1e-15)


def test_replacement_update_worked_example() -> None:
    # Replacement: sub 0 <- (z 3, omega 2/3): V = 3, W = 2/3;
    #   sub 1 <- (6, 1/2): V = (3*2/3 + 6*1/2) / (2/3 + 1/2) = 5 / (7/6) = 30/7, W = 7/6;
    #   sub 0 <- (1, 1/2) again: V = (30/7*7/6 - 3*2/3 + 1*1/2) / (7/6 - 2/3 + 1/2) = 3.5, W = 1.
    tables = EnsembleTables.zeros(1, 1)
    scratch = np.empty((SCRATCH_ROWS, 100))
    args = (PROCESS_NOISE, scratch)
    keys = np.zeros(2, dtype=np.int64)
    update_trajectory(
        *tables.arrays(), 0, keys, np.array([3.0, 6.0]), np.array([2 / 3, 0.5]), True, 0, *args
    )
    close(tables.value[0, 0], 30 / 7, rtol=1e-15)
    close(tables.weight[0, 0], 7 / 6, rtol=1e-15)
    update_trajectory(
        *tables.arrays(), 0, keys[:1], np.array([1.0]), np.array([0.5]), True, 0, *args
    )
    close(tables.value[0, 0], 3.5, rtol=1e-15)
    close(tables.weight[0, 0], 1.0, rtol=1e-15)
    close(tables.sub_value[0, 0, :2], [1.0, 6.0])


def test_replacement_with_zero_weight_leaves_an_empty_ensemble() -> None:
    # W - w_j + w_j' = 0 - 0 + 0: the 0/0 is defined as V = 0, W = 0 (ensemble module doc).
    tables = EnsembleTables.zeros(1, 1)
    update_trajectory(
        *tables.arrays(),
        0,
        np.zeros(1, dtype=np.int64),
        np.array([5.0]),
        np.zeros(1),
        True,
        0,
        PROCESS_NOISE,
        np.empty((SCRATCH_ROWS, 1)),
    )
    assert tables.value[0, 0] == 0.0 and tables.weight[0, 0] == 0.0
    reference = EagerEnsemble()
    reference.update(0, 0, 5.0, 0.0, True, 0)
    assert reference.V(0) == 0.0 and reference.weight[0] == 0.0


def test_stepwise_worked_example() -> None:
    # g = 0, G = 1: every sub-critic j of key 0 has v = 1, w = 1: V = 1, W = 100.
    # g = 3, G = 2: W' = 1/(1/100 + 0.003) = 1000/13, so every w_j decays by 10/13;
    #   v_j' = (10/13 * 1 + 2) / (10/13 + 1) = 36/23, w_j' = 23/13: V = 36/23, W = 2300/13.
    critic = create_critic("stepwise_ens")
    rewards = [0] * 100
    rewards[40] = 1
    move, target = critic.train_and_score(constant_trajectories([rewards]), 0)
    close(move, np.ones((1, 4)))
    rewards[41] = 1
    move, target = critic.train_and_score(constant_trajectories([rewards]), 3)
    close(move, np.full((1, 4), 36 / 23), rtol=1e-15)
    close(target, np.full((1, 4), 36 / 23), rtol=1e-15)
    close(critic.state()["move.weight"][:, 0], np.full(4, 2300 / 13), rtol=1e-15)


def test_bidirectional_worked_example() -> None:
    # Every rover sits on key 0 (obs 0, move 0, target 0) for all 100 steps.
    # g = 0 (lambda 1), two teams, each with r_0 = 1 only:
    #   Q forward targets: return-to-go, 1 at t = 0 and 0 after; U reverse: 0 at t = 0, 1 after.
    #   Team 0: w_q = w_u = 1, combined z_t = 1 with omega 1/(1/1 + 1/1) = 1/2: V = 1, F = G = 1.
    #   Team 1: same targets, w_q = w_u = 2, omega = 1/(1/2 + 1/2) = 1, replacing: V = 1.
    # g = 2, one team, no reward, lambda = 10000/10002:
    #   Q and U: W = 200 decays to 1/(1/200 + 0.002) = 1000/7, w_j: 2 -> 10/7, then +1 = 17/7.
    #   Q targets: all 0 (the bootstraps v_{t+1}, t+1 >= 1, are 0), so q_0 = (10/7) / (17/7)
    #     = 10/17 and q_t = 0 for t >= 1; Q's V = (17/7 * 10/17) / (100 * 17/7) = 1/170.
    #   U targets: z_0 = 0, z_1 = 0, z_t = (1 - lambda) * 1 + lambda z_{t-1} = 1 - lambda^(t-1);
    #     u_0 = 0, u_t = (10/7 * 1 + z_t) / (17/7) = 1 - (7/17) lambda^(t-1) for t >= 1.
    #   Combined: omega = 1/(7/17 + 7/17) = 17/14 at every step, every sub-critic replaced with
    #     the same weight, so V = mean_t (q_t + u_t)
    #     = (10/17 + 99 - (7/17) * (1 - lambda^99) / (1 - lambda)) / 100, and F = V.
    #   W of the combined ensemble: 100 * 17/14 = 850/7.
    critic = create_critic("bidi_ens_td_lambda")
    rewards = [1] + [0] * 99
    move, target = critic.train_and_score(constant_trajectories([rewards, rewards]), 0)
    close(move, np.ones((2, 4)))
    close(target, np.ones((2, 4)))
    state = critic.state()
    close(state["move_combined.sub_weight"][:, 0], np.ones((4, 100)))
    close(state["move_combined.weight"][:, 0], np.full(4, 100.0))

    move, target = critic.train_and_score(constant_trajectories([[0] * 100]), 2)
    lam = 10000 / 10002
    expected = (10 / 17 + 99 - (7 / 17) * (1 - lam**99) / (1 - lam)) / 100
    close(move, np.full((1, 4), expected))
    close(target, np.full((1, 4), expected))
    state = critic.state()
    close(state["move_q.value"][:, 0], np.full(4, 1 / 170))
    close(state["target_q.weight"][:, 0], np.full(4, 1700 / 7))
    close(state["move_combined.weight"][:, 0], np.full(4, 850 / 7))
    close(critic.tables("move_combined").caught_up_sub_weights()[:, 0], np.full((4, 100), 17 / 14))


@pytest.mark.parametrize("seed", range(3))
def test_first_trajectory_bidirectional_scores_g_and_advantage_scores_0(seed: int) -> None:
    # With lambda = 1 and fresh tables, q_t + u_t = return-to-go + past rewards = G at every
    # step, and Advantage's q_t - v_t = 0.
    rng = np.random.default_rng(seed)
    trajectories = random_trajectories(rng, 1, 80, 5, 0.2)
    move, target = create_critic("bidi_ens_td1").train_and_score(trajectories, 0)
    close(move, np.repeat(trajectories.returns()[:, None], 4, axis=1))
    close(target, np.repeat(trajectories.returns()[:, None], 4, axis=1))
    move, target = create_critic("adv_ens_td_lambda").train_and_score(trajectories, 0)
    close(np.abs(move) + np.abs(target), np.zeros((1, 4)))


# -- invariants ----------------------------------------------------------------------------------


def train_random(name: str, seed: int) -> tuple[object, Trajectories]:
    rng = np.random.default_rng(seed)
    critic = create_critic(name)
    for generation in (0, 1, 2, 5, 6, 30):
        trajectories = random_trajectories(rng, 5, 6, 3, 0.1)
        critic.train_and_score(trajectories, generation)
    return critic, trajectories


@pytest.mark.parametrize("name", ENSEMBLE_VARIANTS)
def test_value_is_weighted_mean_of_caught_up_sub_values(name: str) -> None:
    critic, _ = train_random(name, 11)
    checked = 0
    for table_name in critic.table_keys:
        tables = critic.tables(table_name)
        weights = tables.caught_up_sub_weights()
        total = weights.sum(axis=2)
        used = total > 0
        checked += int(used.sum())
        mean = (weights * tables.sub_value).sum(axis=2)[used] / total[used]
        close(tables.value[used], mean, rtol=1e-11)
        close(tables.weight[used], total[used], rtol=1e-11)
        assert not tables.value[~used].any()
    assert checked > 20


@pytest.mark.parametrize("name", ENSEMBLE_VARIANTS)
def test_fitness_is_mean_of_values_over_the_steps(name: str) -> None:
    rng = np.random.default_rng(5)
    critic = create_critic(name)
    critic.train_and_score(random_trajectories(rng, 3, 5, 3, 0.1), 0)
    trajectories = random_trajectories(rng, 3, 5, 3, 0.1)
    move, target = critic.train_and_score(trajectories, 1)
    # The last team's fitness used the final tables, as evaluate does (which trains nothing).
    before = critic.state()
    evaluated_move, evaluated_target = critic.evaluate(trajectories)
    assert all(np.array_equal(before[key], array) for key, array in critic.state().items())
    assert np.array_equal(move[-1], evaluated_move[-1])
    assert np.array_equal(target[-1], evaluated_target[-1])
    for policy, actions, n_actions, fitness in (
        ("move", trajectories.moves, 5, evaluated_move),
        ("target", trajectories.targets, 4, evaluated_target),
    ):
        output = critic.move_output if policy == "move" else critic.target_output
        values = critic.tables(output).value
        keys = trajectories.obs.astype(np.int64) * n_actions + actions
        expected = np.take_along_axis(values[None], keys, axis=2).mean(axis=2)
        close(fitness, expected, rtol=1e-14)


# -- against the eager reference -------------------------------------------------------------------


@st.composite
def runs(draw: st.DrawFn) -> dict:
    """Several generations (increasing, sometimes skipping) of small random batches."""
    calls = draw(st.integers(1, 3))
    generation = draw(st.sampled_from([0, 0, 1, 4]))
    generations = [generation]
    for _ in range(calls - 1):
        generation += draw(st.sampled_from([1, 1, 2, 5, 40]))
        generations.append(generation)
    return {
        "seed": draw(st.integers(0, 2**32 - 1)),
        "generations": generations,
        "episodes": [draw(st.integers(1, 4)) for _ in generations],
        "n_obs": draw(st.integers(1, 4)),
        "n_actions": draw(st.integers(1, 3)),
        "reward_rate": draw(st.sampled_from([0.0, 0.05, 0.3])),
    }


def compare_tables(critic: object, reference: ReferenceEnsembleCritic) -> None:
    state = critic.state()
    for table_name in critic.table_keys:
        fast = critic.tables(table_name)
        sub_weights = fast.caught_up_sub_weights()
        for rover in range(4):
            for policy in ("move", "target"):
                ref_critic = reference.critics[(policy, rover)]
                if table_name in ("u", "v"):
                    ref = ref_critic.obs  # shared by both policies in the fast code
                elif not table_name.startswith(policy):
                    continue
                elif table_name.endswith("_combined"):
                    ref = ref_critic.combined
                else:
                    ref = ref_critic.q
                dense = ref.dense(fast.value.shape[1])
                close(state[f"{table_name}.value"][rover], dense["value"])
                close(state[f"{table_name}.weight"][rover], dense["weight"])
                close(state[f"{table_name}.sub_value"][rover], dense["sub_value"])
                close(sub_weights[rover], dense["sub_weight"])


@pytest.mark.parametrize("name", ENSEMBLE_VARIANTS)
@SMALL
@given(run=runs())
def test_matches_eager_reference(name: str, run: dict) -> None:
    rng = np.random.default_rng(run["seed"])
    critic = create_critic(name)
    reference = ReferenceEnsembleCritic(name)
    for generation, episodes in zip(run["generations"], run["episodes"], strict=True):
        trajectories = random_trajectories(
            rng, episodes, run["n_obs"], run["n_actions"], run["reward_rate"]
        )
        for fast, slow in zip(
            critic.train_and_score(trajectories, generation),
            reference.train_and_score(trajectories, generation),
            strict=True,
        ):
            close(fast, slow)
    compare_tables(critic, reference)
    probe = random_trajectories(rng, 2, run["n_obs"], run["n_actions"], 0.0)
    for fast, slow in zip(critic.evaluate(probe), reference.evaluate(probe), strict=True):
        close(fast, slow)


# -- state ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ENSEMBLE_VARIANTS)
def test_state_round_trip_reproduces_later_results(name: str) -> None:
    critic, _ = train_random(name, 3)
    saved = critic.state()
    rng = np.random.default_rng(99)
    later = [random_trajectories(rng, 4, 6, 3, 0.1) for _ in range(2)]
    expected = [critic.train_and_score(batch, 31 + g) for g, batch in enumerate(later)]
    restored = create_critic(name)
    restored.load_state(saved)
    for g, batch in enumerate(later):
        actual = restored.train_and_score(batch, 31 + g)
        assert np.array_equal(actual[0], expected[g][0])
        assert np.array_equal(actual[1], expected[g][1])
    final, restored_final = critic.state(), restored.state()
    assert final.keys() == restored_final.keys()
    for key in final:
        assert np.array_equal(final[key], restored_final[key]), key
        assert final[key].dtype == restored_final[key].dtype
    # state() returns copies: later training did not change the saved arrays.
    assert any(not np.array_equal(saved[key], final[key]) for key in final)


def test_load_state_rejects_foreign_states() -> None:
    critic = create_critic("bidi_ens_td_lambda")
    with pytest.raises(ValueError, match="missing"):
        critic.load_state(create_critic("sarsa_ens_td_lambda").state())
    state = critic.state()
    state["u.value"] = np.zeros((4, 81))
    with pytest.raises(ValueError, match="u.value"):
        critic.load_state(state)
    state = critic.state()
    state["u.last_generation"] = state["u.last_generation"].astype(np.float64)
    with pytest.raises(ValueError, match="last_generation"):
        critic.load_state(state)


# -- guards and the exp --------------------------------------------------------------------------


def test_rejects_a_clock_running_backwards_and_bad_trajectories() -> None:
    critic = create_critic("adv_ens_td_lambda")
    batch = constant_trajectories([[1] * 100])
    critic.train_and_score(batch, 4)
    critic.train_and_score(batch, 4)  # the same generation again is allowed
    with pytest.raises(ValueError, match="precedes"):
        critic.train_and_score(batch, 3)
    bad = Trajectories(batch.obs + 80, batch.moves, batch.targets, batch.rewards)
    with pytest.raises(ValueError, match="obs"):
        critic.evaluate(bad)
    bad = Trajectories(batch.obs, batch.moves.astype(np.int64), batch.targets, batch.rewards)
    with pytest.raises(ValueError, match="moves"):
        critic.train_and_score(bad, 5)


def test_exp_nonpositive_is_within_an_ulp() -> None:
    rng = np.random.default_rng(0)
    x = np.concatenate(
        [
            [0.0, -0.0, -1e-300, -1e-17, -0.5, -708.3],
            -rng.exponential(3.0, 20000),
            -rng.random(20000) * 708.0,
        ]
    )
    vector = x.copy()
    exp_nonpositive_into(vector, np.empty(x.size, dtype=np.int64))
    scalar = np.array([exp_nonpositive(v) for v in x])
    assert np.array_equal(vector, scalar)
    exact = np.exp(x)
    assert np.all(np.abs(vector - exact) <= np.spacing(exact))
    assert vector[0] == vector[1] == 1.0
    flushed = np.array([-708.4, -745.0, -1e6, -np.inf])
    exp_nonpositive_into(flushed, np.empty(4, dtype=np.int64))
    assert not flushed.any()
