"""The non-ensemble critics (method §3, 4.1, 4.2, 4.4, 4.5, 4.6): worked examples by hand,
invariants, the fast kernels against tests/references/plain_critics.py, and checkpoints."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from bfc.common.trajectories import Trajectories
from bfc.coordinator.critics import variant as variant_spec
from tests.critics.critic_handle import CriticHandle, create_critic
from tests.references.plain_critics import ReferencePlainCritic
from tests.support.examples import examples

VARIANTS = ["stepwise", "sarsa_td_lambda", "bidi_td_lambda", "trajwise", "trajwise_kalman"]
QUICK = examples(25)
Q = 0.001


def same_for_every_rover(obs, moves, rewards, targets=None) -> Trajectories:
    """One episode in which all 4 rovers have the given trajectory (lists of length T)."""
    targets = [0] * len(obs) if targets is None else targets

    def tile(values) -> np.ndarray:
        return np.tile(np.array(values, np.uint8), (1, 4, 1))

    return Trajectories(
        obs=tile(obs),
        moves=tile(moves),
        targets=tile(targets),
        rewards=np.array([rewards], np.uint8),
    )


def move_key(obs: int, move: int) -> int:
    return obs * 5 + move


# Worked examples: rover 0's moving critic. Trajectory A (generation 0) visits key 36 = (7, 1)
# twice and key 19 = (3, 4) once, with rewards [0, 1, 0], so G = 1.
A = same_for_every_rover(obs=[7, 7, 3], moves=[1, 1, 4], rewards=[0, 1, 0])
K36, K19 = move_key(7, 1), move_key(3, 4)


def test_stepwise_by_hand() -> None:
    critic = create_critic("stepwise")
    move_fitness, _ = critic.train_and_score(A, 0)
    state = critic.state()
    # First visits: k* = 1/m and m k* = 1, so both values jump to G = 1.
    # Variances: key 36 (m = 2): inf -> 1 -> 1/2; key 19 (m = 1): inf -> 1.
    assert state["move_value"][0, K36] == 1.0 and state["move_value"][0, K19] == 1.0
    assert state["move_variance"][0, K36] == 0.5 and state["move_variance"][0, K19] == 1.0
    np.testing.assert_array_equal(move_fitness[:, 0], [1.0])  # (1 + 1 + 1) / 3

    # Trajectory B in generation 3: key 36 once, key 19 twice, G = 2.
    b = same_for_every_rover(obs=[7, 3, 3], moves=[1, 4, 4], rewards=[2, 0, 0])
    move_fitness, _ = critic.train_and_score(b, 3)
    state = critic.state()
    # Key 36: p0 = 0.5 + q * (3 - 0) = 0.503, m = 1: k* = 0.503 / 1.503;
    #         v = 1 + 1 * k* * (2 - 1).
    p36 = 0.5 + 3 * Q
    v36 = 1 + p36 / (1 + p36)
    # Key 19: p0 = 1 + 3 q = 1.003, m = 2: k* = 1.003 / (1 + 2 * 1.003), step m k*;
    #         v = 1 + 2 k* (2 - 1); p after two measurements = p0 / (1 + 2 p0) = k*.
    p19 = 1 + 3 * Q
    v19 = 1 + 2 * p19 / (1 + 2 * p19)
    np.testing.assert_allclose(state["move_value"][0, [K36, K19]], [v36, v19], rtol=1e-14)
    np.testing.assert_allclose(
        state["move_variance"][0, [K36, K19]],
        [p36 / (1 + p36), p19 / (1 + 2 * p19)],
        rtol=1e-14,
    )
    assert state["move_last_generation"][0, K36] == 3
    np.testing.assert_allclose(move_fitness[:, 0], [(v36 + 2 * v19) / 3], rtol=1e-14)
    # Keys never visited stay at 0 with infinite variance and clock 0.
    assert state["move_value"][0, 0] == 0 and state["move_variance"][0, 0] == math.inf
    assert state["move_last_generation"][0, 0] == 0


def test_sarsa_by_hand() -> None:
    critic = create_critic("sarsa_td_lambda")
    move_fitness, _ = critic.train_and_score(A, 0)  # lambda_0 = 1
    # Return-to-go targets z = [1, 1, 0]. Gains: key 36 k* = 1/2 (m = 2), key 19 k* = 1.
    # In step order on the updated value: v36 = 0 + (1 - 0)/2 = 0.5, then
    # v36 = 0.5 + (1 - 0.5)/2 = 0.75; v19 = 0 + 1 * (0 - 0) = 0.
    state = critic.state()
    assert state["move_value"][0, K36] == 0.75 and state["move_value"][0, K19] == 0.0
    np.testing.assert_array_equal(move_fitness[:, 0], [0.5])  # (0.75 + 0.75 + 0) / 3

    # Generation 2 with lambda forced to 0.5: keys [19, 36, 36], rewards [1, 0, 2].
    critic.lambda_for = lambda generation: 0.5
    b = same_for_every_rover(obs=[3, 7, 7], moves=[4, 1, 1], rewards=[1, 0, 2])
    move_fitness, _ = critic.train_and_score(b, 2)
    # Targets from the values before: v_{t+1} = [v36, v36] = [0.75, 0.75]:
    # z_2 = 2; z_1 = 0 + 0.5 * 0.75 + 0.5 * 2 = 1.375; z_0 = 1 + 0.375 + 0.6875 = 2.0625.
    # Key 19: p0 = 1 + 2q, k19 = p0 / (1 + p0). Key 36: p0 = 0.5 + 2q, m = 2, k36 = p0/(1 + 2 p0).
    k19 = (1 + 2 * Q) / (2 + 2 * Q)
    k36 = (0.5 + 2 * Q) / (1 + 2 * (0.5 + 2 * Q))
    v19 = 0 + k19 * (2.0625 - 0)
    v36 = 0.75 + k36 * (1.375 - 0.75)
    v36 = v36 + k36 * (2 - v36)
    state = critic.state()
    np.testing.assert_allclose(state["move_value"][0, [K19, K36]], [v19, v36], rtol=1e-14)
    np.testing.assert_allclose(move_fitness[:, 0], [(v19 + 2 * v36) / 3], rtol=1e-14)


def test_bidirectional_by_hand_uses_reverse_targets_for_u() -> None:
    critic = create_critic("bidi_td_lambda")
    move_fitness, _ = critic.train_and_score(A, 0)  # lambda = 1
    state = critic.state()
    # Q as in SARSA: v36 = 0.75, v19 = 0.
    assert state["move_value"][0, K36] == 0.75 and state["move_value"][0, K19] == 0.0
    # U on obs [7, 7, 3] with reverse targets (sums of past rewards) z = [0, 0, 1]:
    # u7 = 0 then 0 (gain 1/2, target 0); u3 = 0 + 1 * (1 - 0) = 1.
    assert state["u_value"][0, 7] == 0.0 and state["u_value"][0, 3] == 1.0
    np.testing.assert_array_equal(state["u_variance"][0, [7, 3]], [0.5, 1.0])
    # C = Q + U: ((0.75 + 0) + (0.75 + 0) + (0 + 1)) / 3. (Forward targets for U, the
    # published code's mistake, would give ((0.75 + 0.75) * 2 + 0) / 3 = 1.)
    np.testing.assert_allclose(move_fitness[:, 0], [2.5 / 3], rtol=1e-14)


def test_trajwise_by_hand() -> None:
    # method §4.5 "trajwise", as the authors ran it: v = 0 and p = +inf at first.
    critic = create_critic("trajwise")
    move_fitness, _ = critic.train_and_score(A, 0)
    # Fresh table: both keys unseen, n = 2, N = 1 (no finite key); F = 0, e = 1;
    # h36 = 2/3, h19 = 1/3. v36 = e / (h36 n) = 1 / (4/3) = 3/4; v19 = 1 / (2/3) = 3/2.
    # p36 = N / (h36^2 n) = 1 / (8/9) = 9/8; p19 = 1 / (2/9) = 9/2. F = (3/4 + 3/4 + 3/2) / 3 = G.
    state = critic.state()
    np.testing.assert_allclose(state["move_value"][0, [K36, K19]], [3 / 4, 3 / 2], rtol=1e-15)
    np.testing.assert_allclose(state["move_variance"][0, [K36, K19]], [9 / 8, 9 / 2], rtol=1e-15)
    np.testing.assert_allclose(move_fitness[:, 0], [1.0], rtol=1e-15)

    # Generation 100, every key known: keys [19, 36, 19], G = 2. Noise q / 100 per generation:
    # p19 = 9/2 + 0.001 = 4.501, p36 = 9/8 + 0.001 = 1.126. h19 = 2/3, h36 = 1/3.
    # F = (3/2 + 3/4 + 3/2) / 3 = 1.25, e = 0.75; S = 1 + (4/9) 4.501 + (1/9) 1.126 = 28.13 / 9.
    b = same_for_every_rover(obs=[3, 7, 3], moves=[4, 1, 4], rewards=[2, 0, 0])
    move_fitness, _ = critic.train_and_score(b, 100)
    s = 28.13 / 9
    v19 = 1.5 + 0.75 * (2 / 3) * 4.501 / s  # the Kalman value step
    v36 = 0.75 + 0.75 * (1 / 3) * 1.126 / s
    # Chained rule: 36's first occurrence (t = 1) is the latest, so r = p36 = 1.126; then
    # t = 0 (19): r = 1.126 (1 - (4/9) 4.501 / S), p19 = r;
    # t = 1 (36): r = r (1 - (1/9) 1.126 / S), p36 = r;
    # t = 2 (19): r = r (1 - (4/9) 4.501 / S), p19 = r (p_x is always the prior of S).
    r0 = 1.126 * (1 - (4 / 9) * 4.501 / s)
    r1 = r0 * (1 - (1 / 9) * 1.126 / s)
    r2 = r1 * (1 - (4 / 9) * 4.501 / s)
    state = critic.state()
    np.testing.assert_allclose(state["move_value"][0, [K19, K36]], [v19, v36], rtol=1e-14)
    np.testing.assert_allclose(state["move_variance"][0, [K19, K36]], [r2, r1], rtol=1e-14)
    # Far below the correct per-key posteriors p (1 - h^2 p / S): the bug that stops it learning.
    assert r2 < 4.501 * (1 - (4 / 9) * 4.501 / s) / 3
    assert r1 < 1.126 * (1 - (1 / 9) * 1.126 / s) / 2
    assert list(state["move_last_generation"][0, [K19, K36]]) == [100, 100]
    np.testing.assert_allclose(move_fitness[:, 0], [(2 * v19 + v36) / 3], rtol=1e-14)

    # A later team of generation 100 (no more noise) with one unseen key, 2 = (0, 2), and the
    # known key 19: n = 1, h = 1/2 each; N = 1 + (1/4) p19; F = v19 / 2, e = 1 - v19 / 2.
    # Only key 2 learns: v2 = e / (1/2) = 2 e, p2 = N / (1/4) = 4 N; F becomes G = 1.
    c = same_for_every_rover(obs=[0, 3], moves=[2, 4], rewards=[1, 0])
    move_fitness, _ = critic.train_and_score(c, 100)
    state = critic.state()
    e = 1 - v19 / 2
    np.testing.assert_allclose(
        state["move_value"][0, [move_key(0, 2), K19]], [2 * e, v19], rtol=1e-14
    )
    np.testing.assert_allclose(
        state["move_variance"][0, [move_key(0, 2), K19]], [4 * (1 + r2 / 4), r2], rtol=1e-14
    )
    np.testing.assert_allclose(move_fitness[:, 0], [1.0], rtol=1e-14)


def test_trajwise_kalman_by_hand() -> None:
    critic = create_critic("trajwise_kalman")
    move_fitness, _ = critic.train_and_score(A, 0)
    # v = 0, p = 1 everywhere; F = 0, e = G - F = 1; h36 = 2/3, h19 = 1/3.
    # S = 1 + (4/9) 1 + (1/9) 1 = 14/9.
    # v36 = e h36 p / S = (2/3)(9/14) = 3/7;  v19 = (1/3)(9/14) = 3/14.
    # p36 = 1 (1 - (4/9)/(14/9)) = 5/7;       p19 = 1 - (1/9)/(14/9) = 13/14.
    state = critic.state()
    np.testing.assert_allclose(state["move_value"][0, [K36, K19]], [3 / 7, 3 / 14], rtol=1e-14)
    np.testing.assert_allclose(state["move_variance"][0, [K36, K19]], [5 / 7, 13 / 14], rtol=1e-14)
    np.testing.assert_allclose(move_fitness[:, 0], [(2 * 3 / 7 + 3 / 14) / 3], rtol=1e-14)

    # Generation 50: key 19 three times (h = 1), G = 3. Process noise q / 100 per generation
    # since its last update at 0: p = 13/14 + 50 q / 100. F = v19 = 3/14, e = 3 - 3/14.
    b = same_for_every_rover(obs=[3, 3, 3], moves=[4, 4, 4], rewards=[0, 0, 3])
    move_fitness, _ = critic.train_and_score(b, 50)
    p = 13 / 14 + 50 * Q / 100
    v19 = 3 / 14 + (3 - 3 / 14) * p / (1 + p)
    state = critic.state()
    np.testing.assert_allclose(state["move_value"][0, K19], v19, rtol=1e-14)
    np.testing.assert_allclose(state["move_variance"][0, K19], p / (1 + p), rtol=1e-14)
    assert state["move_last_generation"][0, K19] == 50
    np.testing.assert_allclose(move_fitness[:, 0], [v19], rtol=1e-14)
    # Key 36 was not in this trajectory: untouched.
    np.testing.assert_allclose(state["move_value"][0, K36], 3 / 7, rtol=1e-14)
    assert state["move_last_generation"][0, K36] == 0


def test_later_team_sees_earlier_team_of_same_generation() -> None:
    # method §3: team 1 is scored after training on teams 0 and 1; no decay within a generation.
    two = Trajectories(
        obs=np.concatenate([A.obs, A.obs]),
        moves=np.concatenate([A.moves, A.moves]),
        targets=np.concatenate([A.targets, A.targets]),
        rewards=np.array([[0, 1, 0], [0, 0, 0]], np.uint8),
    )
    move_fitness, _ = create_critic("stepwise").train_and_score(two, 4)
    # Team 0: both keys to 1. Team 1 (G = 0): key 36 p0 = 1/2, m = 2, m k* = 2 (1/2)/(1 + 1)
    # = 1/2 -> v36 = 1/2; key 19 p0 = 1, m k* = 1/2 -> v19 = 1/2.
    np.testing.assert_array_equal(move_fitness[:, 0], [1.0, 0.5])


# --- invariants ------------------------------------------------------------------------------


def distinct_keys_episode(rewards: np.ndarray) -> Trajectories:
    """One episode of T <= 80 steps whose rovers never repeat an observation."""
    steps = rewards.size
    obs = np.tile(np.arange(steps, dtype=np.uint8), (1, 4, 1))
    return Trajectories(obs=obs, moves=obs % 5, targets=obs % 4, rewards=rewards[None])


@QUICK
@given(rewards=st.lists(st.integers(0, 3), min_size=1, max_size=80))
def test_lambda_one_first_visit_bidirectional_scores_g(rewards: list[int]) -> None:
    # Every key new (gain 1), lambda_0 = 1: Q(x_t) = return-to-go, U(o_t) = sum of past
    # rewards, so C = G at every step and F = G; SARSA's F is the mean return-to-go.
    r = np.array(rewards, np.uint8)
    episode = distinct_keys_episode(r)
    score = float(r.sum())
    bidi, _ = create_critic("bidi_td_lambda").train_and_score(episode, 0)
    np.testing.assert_allclose(bidi, score, rtol=0, atol=1e-12)
    sarsa, _ = create_critic("sarsa_td_lambda").train_and_score(episode, 0)
    to_go = np.cumsum(r[::-1])[::-1]
    np.testing.assert_allclose(sarsa, to_go.mean(), rtol=0, atol=1e-12)


def random_batch(rng: np.random.Generator, episodes: int, steps: int = 100) -> Trajectories:
    """Random trajectories on a small key subset, so keys repeat within and across episodes."""
    obs_pool = rng.choice(80, size=rng.integers(1, 5), replace=False)
    shape = (episodes, 4, steps)
    return Trajectories(
        obs=rng.choice(obs_pool, size=shape).astype(np.uint8),
        moves=rng.choice(rng.choice(5, size=2), size=shape).astype(np.uint8),
        targets=rng.choice(rng.choice(4, size=2), size=shape).astype(np.uint8),
        rewards=rng.choice([0, 0, 0, 0, 1, 2], size=(episodes, steps)).astype(np.uint8),
    )


@pytest.mark.parametrize("variant", VARIANTS)
def test_fitness_is_mean_of_step_values(variant: str) -> None:
    rng = np.random.default_rng(7)
    critic = create_critic(variant)
    critic.train_and_score(random_batch(rng, 5), 0)
    critic.train_and_score(random_batch(rng, 5), 9)
    batch = random_batch(rng, 3)
    state = critic.state()
    rovers = np.arange(4)[None, :, None]
    c_move = state["move_value"][rovers, batch.obs * 5 + batch.moves]
    c_target = state["target_value"][rovers, batch.obs * 4 + batch.targets]
    if variant == "bidi_td_lambda":
        c_move = c_move + state["u_value"][rovers, batch.obs]
        c_target = c_target + state["u_value"][rovers, batch.obs]
    move_fitness, target_fitness = critic.evaluate(batch)
    np.testing.assert_allclose(move_fitness, c_move.mean(axis=2), rtol=1e-13)
    np.testing.assert_allclose(target_fitness, c_target.mean(axis=2), rtol=1e-13)


# --- fast code against the slow reference ----------------------------------------------------


def effective_variances(critic: CriticHandle, clock: int) -> dict[str, np.ndarray]:
    """The fast tables' variances with the lazily deferred process noise applied up to clock."""
    state = critic.state()
    out = {}
    for name, array in state.items():
        if name.endswith("_variance"):
            last = state[name.replace("_variance", "_last_generation")]
            out[name] = array + critic.process_noise * (clock - last)  # inf stays inf
    return out


def shared_u_name(reference_name: str) -> str:
    """The fast table holding a reference table: move_u_value and target_u_value -> u_value."""
    if "_u_" in reference_name:
        return reference_name.removeprefix("move_").removeprefix("target_")
    return reference_name


generation_steps = st.lists(st.sampled_from([0, 1, 2, 5, 400, 3000]), min_size=1, max_size=4)


@pytest.mark.parametrize("variant", VARIANTS)
@QUICK
@given(
    start=st.sampled_from([0, 1, 3]),
    steps=generation_steps,
    lam=st.sampled_from(["schedule", 0.0, 0.4, 1.0]),
    episodes=st.integers(1, 6),
    seed=st.integers(0, 2**32 - 1),
)
def test_matches_reference(variant, start, steps, lam, episodes, seed) -> None:
    rng = np.random.default_rng(seed)
    fast = create_critic(variant)
    if lam == "schedule":
        reference = ReferencePlainCritic(variant)
    else:
        fast.lambda_for = lambda generation: lam
        reference = ReferencePlainCritic(variant, lambda_for=lambda generation: lam)
    generation = start
    for step in steps:
        generation += step
        batch = random_batch(rng, int(rng.integers(1, episodes + 1)))
        got = fast.train_and_score(batch, generation)
        want = reference.train_and_score(batch, generation)
        for g, w in zip(got, want, strict=True):
            np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-12)
    want_tables = reference.dense_tables()
    got_state = fast.state()
    got_variances = effective_variances(fast, generation)
    # The fast code keeps one U table per rover for the rover's two critics (they get the same
    # updates); the reference keeps one per critic, so both of its U tables must match it.
    fast_name = {name: shared_u_name(name) for name in want_tables}
    assert set(fast_name.values()) == {n for n in got_state if not n.endswith("generation")}
    for name, want in want_tables.items():
        source = got_variances if name.endswith("_variance") else got_state
        got = source[fast_name[name]]
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12, err_msg=name)
    batch = random_batch(rng, 2)
    for g, w in zip(fast.evaluate(batch), reference.evaluate(batch), strict=True):
        np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-12)


# --- registry, schedules, checkpoints, errors ------------------------------------------------


def test_registered_with_table_1_rows() -> None:
    rows = {
        name: (variant_spec(name).paper_row, variant_spec(name).paper_score) for name in VARIANTS
    }
    assert rows == {
        "stepwise": ("Step-Wise", (3.5, 0.15)),
        "sarsa_td_lambda": ("SARSA TD(lambda)", (3.6, 0.13)),
        "bidi_td_lambda": ("Bidirectional TD(lambda)", (1.3, 0.72)),
        "trajwise": ("Trajectory-Wise", (0.7, 0.16)),
        "trajwise_kalman": (None, None),
    }
    assert not variant_spec("trajwise_kalman").in_paper


@pytest.mark.parametrize("variant", ["sarsa_td_lambda", "bidi_td_lambda"])
def test_td_variants_use_td_lambda_schedule(variant: str) -> None:
    critic = create_critic(variant)
    assert critic.lambda_for(0) == 1.0
    assert critic.lambda_for(1) == 10000 / 10001
    assert critic.lambda_for(5999) == pytest.approx(0.625, abs=1e-4)


@pytest.mark.parametrize("variant", ["stepwise", "trajwise", "trajwise_kalman"])
def test_untraced_variants_have_no_lambda(variant: str) -> None:
    assert math.isnan(create_critic(variant).lambda_for(10))


@pytest.mark.parametrize("variant", VARIANTS)
def test_state_round_trip_reproduces_later_results(variant: str) -> None:
    rng = np.random.default_rng(11)
    original = create_critic(variant)
    original.train_and_score(random_batch(rng, 4), 0)
    original.train_and_score(random_batch(rng, 4), 6)
    saved = original.state()
    restored = create_critic(variant)
    restored.load_state(saved)
    for generation in (6, 7, 30):
        batch = random_batch(rng, 4)
        for a, b in zip(
            original.train_and_score(batch, generation),
            restored.train_and_score(batch, generation),
            strict=True,
        ):
            np.testing.assert_array_equal(a, b)
    after_a, after_b = original.state(), restored.state()
    assert set(after_a) == set(after_b)
    for name in after_a:
        np.testing.assert_array_equal(after_a[name], after_b[name])
        assert after_a[name].dtype == after_b[name].dtype
    # state() is a copy, and load_state copies too.
    saved["move_value"][:] = 123.0
    assert not np.any(restored.state()["move_value"] == 123.0)


@pytest.mark.parametrize("variant", VARIANTS)
def test_load_state_rejects_foreign_tables(variant: str) -> None:
    critic = create_critic(variant)
    state = critic.state()
    with pytest.raises(ValueError):
        critic.load_state({**state, "extra": np.zeros(1)})
    with pytest.raises(ValueError):
        critic.load_state({**state, "move_value": np.zeros((4, 399))})
    with pytest.raises(ValueError):
        critic.load_state({**state, "move_last_generation": np.zeros((4, 400))})


def test_rejects_out_of_range_and_backwards_generation() -> None:
    critic = create_critic("sarsa_td_lambda")
    bad = same_for_every_rover(obs=[80, 0, 0], moves=[0, 0, 0], rewards=[0, 0, 0])
    with pytest.raises(ValueError):
        critic.train_and_score(bad, 0)
    bad = same_for_every_rover(obs=[0, 0, 0], moves=[5, 0, 0], rewards=[0, 0, 0])
    with pytest.raises(ValueError):
        critic.evaluate(bad)
    wide = Trajectories(
        obs=A.obs.astype(np.int64), moves=A.moves, targets=A.targets, rewards=A.rewards
    )
    with pytest.raises(ValueError):
        critic.train_and_score(wide, 0)  # a cast to uint8 could wrap bad values into range
    critic.train_and_score(A, 3)
    with pytest.raises(ValueError):
        critic.train_and_score(A, 2)


@pytest.mark.parametrize("variant", VARIANTS)
def test_no_episodes(variant: str) -> None:
    empty = random_batch(np.random.default_rng(0), 0)
    move_fitness, target_fitness = create_critic(variant).train_and_score(empty, 0)
    assert move_fitness.shape == target_fitness.shape == (0, 4)


@pytest.mark.parametrize("variant", VARIANTS)
def test_evaluate_trains_nothing(variant: str) -> None:
    rng = np.random.default_rng(3)
    critic = create_critic(variant)
    critic.train_and_score(random_batch(rng, 3), 0)
    before = critic.state()
    critic.evaluate(random_batch(rng, 3))
    after = critic.state()
    for name in before:
        np.testing.assert_array_equal(before[name], after[name])
