"""The CEM (method §2): the Dirichlet sampler, the smoothed Dirichlet fit and the update, against
tests/references/cem.py, scipy and hand-made cases."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy import optimize, stats

from bfc.coordinator.science import cem
from bfc.coordinator.science import dirichlet_sampling as gamma
from bfc.coordinator.science.dirichlet_fit import (
    ALPHA_FLOOR,
    sample_dirichlet,
    solve_row,
    solve_rows,
)
from tests.references import cem as reference
from tests.support.examples import examples

QUICK = examples(20)


def random_state(seed: int, spread: float) -> cem.CemState:
    """Alphas exp(N(0, spread^2)) per entry and members drawn from them."""
    rng = np.random.default_rng(seed)
    move_alpha = np.exp(rng.normal(0.0, spread, size=(4, 80, 5)))
    target_alpha = np.exp(rng.normal(0.0, spread, size=(4, 80, 4)))
    move = np.stack([sample_dirichlet(move_alpha[i], 50, 100 + i) for i in range(4)])
    target = np.stack([sample_dirichlet(target_alpha[i], 50, 200 + i) for i in range(4)])
    return cem.CemState(move_alpha, target_alpha, move, target)


def generation_inputs(seed: int) -> dict[str, np.ndarray]:
    """Fitness with many ties (rounded), shuffled orders and sampling seeds."""
    rng = np.random.default_rng(seed)
    return {
        "move_fitness": np.round(rng.normal(size=(50, 4)), 1),
        "target_fitness": np.round(rng.normal(size=(50, 4))),
        "move_order": np.stack([rng.permutation(50) for _ in range(4)]),
        "target_order": np.stack([rng.permutation(50) for _ in range(4)]),
        "sample_seeds_move": rng.integers(0, 2**64, size=4, dtype=np.uint64),
        "sample_seeds_target": rng.integers(0, 2**64, size=4, dtype=np.uint64),
    }


def hard_rows(seed: int, rows: int, size: int) -> tuple[np.ndarray, np.ndarray]:
    """alpha_old log-uniform on [1e-6, 1e4], elites unrelated to it, with near-zero and zero p."""
    rng = np.random.default_rng(seed)
    alpha_old = np.exp(rng.uniform(np.log(1e-6), np.log(1e4), size=(rows, size)))
    elites = np.stack(
        [
            sample_dirichlet(np.exp(rng.normal(0.0, 2.0, size=(1, size))), 25, row)[:, 0]
            for row in range(rows)
        ]
    )
    elites[rng.random(elites.shape) < 0.02] = 0.0  # exact zeros: ln(TINY) = -744.4
    return alpha_old, np.log(elites + reference.TINY).mean(axis=1)


# -- sampler -----------------------------------------------------------------------------------


def test_sampler_equals_reference_draw_for_draw() -> None:
    rng = np.random.default_rng(3)
    alpha = np.exp(rng.normal(0.0, 3.0, size=(24, 5)))
    alpha[0] = 1.0
    alpha[1] = ALPHA_FLOOR
    alpha[2] = [1e-6, 1.0, 1e4, 0.5, 1e8]
    alpha[3] = [0.999999, 1.0, 1.000001, 2.0, 0.01]
    fast = sample_dirichlet(alpha, 15, 987654321)
    assert np.array_equal(fast, reference.sample_dirichlet(alpha, 15, 987654321))


@QUICK
@given(
    seed=st.integers(0, 2**64 - 1),
    log_alpha=st.lists(st.floats(-12.0, 12.0), min_size=12, max_size=12),
    size=st.sampled_from([2, 4, 5]),
)
def test_sampler_equals_reference_for_random_alphas(
    seed: int, log_alpha: list[float], size: int
) -> None:
    alpha = np.exp(np.array(log_alpha[: 12 // size * size])).reshape(-1, size)
    fast = sample_dirichlet(alpha, 3, seed)
    assert np.array_equal(fast, reference.sample_dirichlet(alpha, 3, seed))


def test_ziggurat_tables_follow_their_construction() -> None:
    tables = (gamma.ZIGGURAT_WIDTH, gamma.ZIGGURAT_INNER, gamma.ZIGGURAT_HEIGHT)
    for fast, slow in zip(tables, reference.ziggurat_tables(), strict=True):
        assert np.array_equal(fast, np.array(slow, dtype=fast.dtype))
    x = gamma.ZIGGURAT_WIDTH * 2.0**52
    assert gamma.ZIGGURAT_INNER[255] == 0 and gamma.ZIGGURAT_HEIGHT[256] == 1.0
    assert np.all(np.diff(x) < 0) and x[1] == gamma.ZIGGURAT_TAIL
    # Every layer has area v, the last one included (R and v close the recursion).
    areas = x * np.diff(gamma.ZIGGURAT_HEIGHT)
    assert np.abs(areas / float(gamma.ZIGGURAT_V) - 1.0).max() < 1e-12


def _first_raw_draws(seed: int, components: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Raw draws 0 and 1 of the given components (numpy's uint64 arithmetic wraps)."""
    with np.errstate(over="ignore"):
        draws = []
        for offset in (1, 2):
            z = np.uint64(seed) + ((components << np.uint64(32)) + np.uint64(offset)) * np.uint64(
                0x9E3779B97F4A7C15
            )
            z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
            z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
            draws.append(z ^ (z >> np.uint64(31)))
    return draws[0], draws[1]


@pytest.mark.parametrize("shape", [1.0, 1.5, 3.0])
def test_rare_paths_of_the_gamma_variates_equal_the_reference(shape: float) -> None:
    seed = 20240611
    components = np.arange(400_000, dtype=np.uint64)
    z, second = _first_raw_draws(seed, components)
    layer = (z & np.uint64(255)).astype(np.int64)
    outer = (z >> np.uint64(12)) >= gamma.ZIGGURAT_INNER[layer]
    d = shape - 1.0 / 3.0
    x = (z >> np.uint64(12)).astype(np.float64) * gamma.ZIGGURAT_WIDTH[layer]
    t = np.where(z & np.uint64(256), -x, x) / np.sqrt(9.0 * d)
    u = (second >> np.uint64(11)).astype(np.float64) * 2.0**-53
    squeeze = np.array([reference.squeeze(d, float(value)) for value in t[:20000]])
    cases = {
        "tail": np.flatnonzero(outer & (layer == 0))[:6],
        "wedge": np.flatnonzero(outer & (layer > 0))[:6],
        "squeeze fails": np.flatnonzero(~outer[:20000] & (u[:20000] >= squeeze))[:12],
    }
    if shape < 2.0:  # else v = 1 + c x > 0 for every x of the inner boxes
        cases["v <= 0"] = np.flatnonzero(~outer & (t <= -1.0))[:6]
    for name, chosen in cases.items():
        assert len(chosen) > 0, name
        first = chosen.astype(np.uint64) << np.uint64(32)
        value, w = np.empty(len(chosen)), np.empty(len(chosen))
        gamma.gamma_batch(
            np.full(len(chosen), d),
            np.full(len(chosen), 1.0 / np.sqrt(9.0 * d)),
            np.uint64(seed),
            first,
            value,
            w,
        )
        for i, q in enumerate(chosen):
            expected = reference.gamma(reference.Draws(seed, int(q) << 32), shape)
            assert (value[i], w[i]) == expected, name
            assert (
                gamma.gamma_from(d, 1.0 / np.sqrt(9.0 * d), np.uint64(seed), first[i]) == expected
            )


@pytest.mark.parametrize("shape", [1.0, 1.37, 2.5, 40.0])
def test_gamma_variates_and_their_w(shape: float) -> None:
    m = 40_000
    d = np.full(m, shape - 1.0 / 3.0)
    c = 1.0 / np.sqrt(9.0 * d)
    first = np.arange(m, dtype=np.uint64) << np.uint64(32)
    value, w = np.empty(m), np.empty(m)
    gamma.gamma_batch(d, c, np.uint64(7), first, value, w)
    # The rounds equal the plain transcription of G.
    for i in range(0, m, 97):
        assert gamma.gamma_from(d[i], c[i], np.uint64(7), first[i]) == (value[i], w[i])
    assert stats.kstest(value, stats.gamma(shape).cdf).pvalue > 1e-4
    # w is uniform on (0, 1] and independent of the variate (the U of Gamma(a) = G(a + 1) U^(1/a)).
    assert np.all((w > 0.0) & (w <= 1.0))
    low = value < np.median(value)
    for part in (w[low], w[~low]):
        assert stats.kstest(part, "uniform").pvalue > 1e-4
    assert abs(stats.spearmanr(value, w).statistic) < 5.0 / np.sqrt(m)


def test_components_own_their_draws() -> None:
    alpha = np.exp(np.random.default_rng(5).normal(0.0, 1.0, size=(6, 4)))
    draws = sample_dirichlet(alpha, 9, 77)
    assert np.array_equal(sample_dirichlet(alpha, 4, 77), draws[:4])
    changed = alpha.copy()
    changed[2] = [0.1, 5.0, 0.01, 1.0]
    other = sample_dirichlet(changed, 9, 77)
    rows = [0, 1, 3, 4, 5]
    assert np.array_equal(other[:, rows], draws[:, rows]) and not np.array_equal(other, draws)


@pytest.mark.parametrize(
    "row",
    [[ALPHA_FLOOR] * 5, [ALPHA_FLOOR, 1.0, ALPHA_FLOOR, ALPHA_FLOOR, 1e-3], [1e8] * 5, [1e-3] * 4],
)
def test_sampler_invariants_hold_at_extreme_alphas(row: list[float]) -> None:
    draws = sample_dirichlet(np.array([row] * 10), 200, 11)
    assert np.all(np.isfinite(draws)) and np.all(draws >= 0.0)
    assert np.abs(draws.sum(axis=-1) - 1.0).max() < 1e-12
    assert np.all(draws.max(axis=-1) > 0.0)


def test_sample_means_and_marginals_match_the_dirichlet() -> None:
    alpha = np.array(
        [
            [1.0, 1.0, 1.0, 1.0, 1.0],
            [0.1, 0.5, 2.0, 5.0, 10.0],
            [1e-3, 1e-2, 0.3, 0.9, 3.0],
            [50.0, 50.0, 100.0, 1.0, 1.0],
        ]
    )
    count = 20000
    draws = sample_dirichlet(alpha, count, 2024)
    total = alpha.sum(axis=1, keepdims=True)
    mean = alpha / total
    # Standard error of a sample mean of p_k ~ Beta(a_k, A - a_k). 5 standard errors: with 20
    # comparisons a correct sampler fails with probability below 1e-5 (and the seed is fixed).
    standard_error = np.sqrt(mean * (1.0 - mean) / (total + 1.0) / count)
    assert np.all(np.abs(draws.mean(axis=0) - mean) <= 5.0 * standard_error)
    # Whole marginal distributions: Kolmogorov-Smirnov against Beta(a_k, A - a_k), where the
    # doubles can hold the distribution; for a_k < 0.05 much of the mass lies below 1e-300 (half
    # of it at a_k = 1e-3), so there compare the fraction of draws below 1e-300 (binomial,
    # 5 standard errors) instead.
    for o in range(alpha.shape[0]):
        for k in range(alpha.shape[1]):
            marginal = stats.beta(alpha[o, k], total[o, 0] - alpha[o, k])
            if alpha[o, k] >= 0.05:
                assert stats.kstest(draws[:, o, k], marginal.cdf).pvalue > 1e-4
            else:
                below = marginal.cdf(1e-300)
                error = np.sqrt(below * (1.0 - below) / count)
                assert abs(np.mean(draws[:, o, k] < 1e-300) - below) <= 5.0 * error


# -- fit ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("size", [2, 4, 5])
def test_fit_meets_the_stationarity_residual_on_hard_random_cases(size: int) -> None:
    alpha_old, mean_log = hard_rows(size, 300, size)
    alpha, residual, iterations, safeguarded = solve_rows(alpha_old, mean_log, 10.0)
    assert np.all(np.isfinite(alpha)) and np.all(alpha >= ALPHA_FLOOR)
    assert residual.max() < 1e-9 and safeguarded.any()
    single, work = np.empty(size), np.empty((7, size))  # the lockstep gives solve_row's numbers
    for row in range(300):
        outcome = solve_row(alpha_old[row], mean_log[row], 10.0, single, work)
        assert outcome == (residual[row], iterations[row], safeguarded[row])
        assert np.array_equal(single, alpha[row])
    target = reference.stationarity_target(alpha_old, mean_log)
    # Judged with scipy's digamma. At alpha ~ 1e-6, psi ~ -1e6 carries 1e-10 of rounding.
    assert np.abs(reference.residual(alpha, target)).max() < 1e-9


def test_fit_from_a_warm_start_takes_a_few_newton_steps() -> None:
    state = random_state(1, 1.0)
    rng = np.random.default_rng(2)
    alpha_old = state.move_alpha.reshape(-1, 5)
    members = np.stack([rng.choice(50, 25, replace=False) for _ in range(4)])
    mean_log = np.concatenate(
        [reference.mean_log(state.move_policies[i], members[i]) for i in range(4)]
    )
    _, residual, iterations, safeguarded = solve_rows(alpha_old, mean_log, 10.0)
    assert residual.max() < 1e-12
    assert not safeguarded.any()
    assert iterations.max() <= 6 and iterations.mean() < 4.5


def test_fit_safeguard_handles_elites_far_from_the_old_distribution() -> None:
    # Found by the hard random cases: Newton from alpha_old crawls here (step 1/2048).
    alpha_old = np.array([[1.95470631, 1868.72558, 0.0253379542, 3514.83496, 0.0997603897]])
    mean_log = np.array([[-4.34813223, -15.1048678, -0.0175240685, -7.47177273, -88.3906285]])
    alpha, residual, _, safeguarded = solve_rows(alpha_old, mean_log, 10.0)
    assert safeguarded[0] and residual[0] < 1e-12
    target = reference.stationarity_target(alpha_old, mean_log)
    assert np.abs(reference.residual(alpha, target)).max() < 1e-12


def test_fit_when_every_elite_has_probability_zero() -> None:
    alpha_old = np.ones((1, 5))
    mean_log = np.full((1, 5), np.log(reference.TINY))
    mean_log[0, 0] = 0.0  # the elites all put probability 1 on action 0
    alpha, residual, _, _ = solve_rows(alpha_old, mean_log, 10.0)
    assert residual[0] < 1e-12
    assert alpha[0, 0] > alpha[0, 1] and np.all(alpha[0, 1:] > 1e-3)


@pytest.mark.parametrize("size", [2, 3, 5])
@pytest.mark.parametrize("case", range(3))
def test_fit_is_the_minimum_of_the_spec_objective(size: int, case: int) -> None:
    rng = np.random.default_rng(10 * size + case)
    alpha_old = np.exp(rng.uniform(np.log(0.05), np.log(50.0), size=size))
    elites = sample_dirichlet(np.exp(rng.normal(0.0, 1.5, size=(1, size))), 25, case)[:, 0]
    elites[0, 0] = 0.0
    mean_log = np.log(elites + reference.TINY).mean(axis=0)
    alpha = solve_rows(alpha_old[None], mean_log[None], 10.0)[0][0]

    def objective(log_alpha: np.ndarray) -> float:
        return reference.objective(np.exp(log_alpha), elites, alpha_old)

    # Derivative-free (Powell) in log-alpha space from alpha_old: only the objective is used.
    found = optimize.minimize(
        objective, np.log(alpha_old), method="Powell", options={"xtol": 1e-12, "ftol": 1e-15}
    )
    assert np.abs(np.exp(found.x) / alpha - 1.0).max() < 1e-5
    assert objective(np.log(alpha)) <= found.fun + 1e-12


# -- elites and the update ----------------------------------------------------------------------


@QUICK
@given(st.lists(st.integers(-3, 3), min_size=50, max_size=50))
def test_rank_teams_is_a_stable_descending_argsort(values: list[int]) -> None:
    fitness = np.array(values, dtype=np.float64)
    assert np.array_equal(cem.rank_teams(fitness), np.argsort(-fitness, kind="stable"))


def test_ties_keep_the_shuffled_team_order() -> None:
    state = random_state(4, 1.0)
    inputs = generation_inputs(5)
    fitness = np.zeros((50, 4))
    fitness[[7, 3, 40, 12], :] = 2.0  # four tied best teams: survive in team order 3, 7, 12, 40
    fitness[[20, 1], :] = 1.0  # then teams 1, 20; every other team ties at 0, in team order
    inputs["move_fitness"] = fitness
    new = cem.update(state, **inputs)
    teams = [3, 7, 12, 40, 1, 20, 0, 2, 4, 5, 6, 8, 9]
    for rover in range(4):
        members = inputs["move_order"][rover, teams]
        assert np.array_equal(new.move_policies[rover, :13], state.move_policies[rover, members])


def test_elite_mean_log_equals_the_plain_mean_of_logs() -> None:
    rng = np.random.default_rng(9)
    policies = sample_dirichlet(np.full((80, 5), 0.02), 50, 9)  # many entries near 0 or 0
    policies[3, :5, 0] = [0.0, 1e-300, 1e-17, 2e-16, 1.0]
    members = rng.choice(50, 25, replace=False)
    members[0] = 3
    out = np.empty((80, 5))
    cem._elite_mean_log(policies, members, out)
    expected = reference.mean_log(policies, members)
    assert np.abs(out - expected).max() <= 1e-13 * np.abs(expected).max()


@pytest.mark.parametrize("seed", [0, 1])
def test_update_equals_reference(seed: int) -> None:
    # Moderate alphas: with alpha ~ 1e3 and more, rounding at 1e-15 in the residual alone moves
    # alpha by ~1e-12 relative (the scale of alpha is weakly determined), in either solver.
    state = random_state(seed, 1.0 + 0.5 * seed)
    inputs = generation_inputs(seed)
    new = cem.update(state, **inputs)
    for kind in ("move", "target"):
        for rover in range(4):
            alpha, policies = reference.update_population(
                getattr(state, f"{kind}_alpha")[rover],
                getattr(state, f"{kind}_policies")[rover],
                inputs[f"{kind}_fitness"][:, rover],
                inputs[f"{kind}_order"][rover],
                int(inputs[f"sample_seeds_{kind}"][rover]),
            )
            fast_alpha = getattr(new, f"{kind}_alpha")[rover]
            fast_policies = getattr(new, f"{kind}_policies")[rover]
            assert np.abs(fast_alpha / alpha - 1.0).max() < 1e-12
            assert np.array_equal(fast_policies[:13], policies[:13])
            assert np.abs(fast_policies[13:] - policies[13:]).max() < 1e-12


def test_initial_state_equals_reference() -> None:
    move_seeds = np.array([1, 2, 3, 2**64 - 1], dtype=np.uint64)
    target_seeds = np.array([5, 6, 7, 8], dtype=np.uint64)
    state = cem.initial_state(move_seeds, target_seeds)
    for kind, seeds, size in (("move", move_seeds, 5), ("target", target_seeds, 4)):
        alpha, policies = reference.initial_populations(seeds, size)
        assert np.array_equal(getattr(state, f"{kind}_alpha"), alpha)
        assert np.array_equal(getattr(state, f"{kind}_policies"), policies)


def test_update_returns_a_new_read_only_state_and_leaves_its_input() -> None:
    state = random_state(6, 1.0)
    before = {name: getattr(state, name).copy() for name in cem._SHAPES}
    new = cem.update(state, **generation_inputs(6))
    for name in cem._SHAPES:
        assert np.array_equal(getattr(state, name), before[name])
        array = getattr(new, name)
        assert not array.flags.writeable and array.shape == cem._SHAPES[name]
    policies = np.concatenate([new.move_policies.ravel(), new.target_policies.ravel()])
    assert np.all(policies >= 0.0)
    assert np.abs(new.move_policies.sum(-1) - 1.0).max() < 1e-12
    assert np.abs(new.target_policies.sum(-1) - 1.0).max() < 1e-12


@pytest.mark.parametrize(
    "change",
    [
        {"move_fitness": np.full((50, 4), np.nan)},
        {"target_fitness": np.zeros((49, 4))},
        {"move_order": np.zeros((4, 50), dtype=np.int64)},
        {"move_order": np.stack([np.roll(np.arange(50), 1)] * 3 + [np.arange(1, 51)])},
        {"target_order": np.stack([np.arange(50)] * 3 + [np.r_[np.arange(49), 48]])},
        {"target_order": np.stack([np.arange(50)] * 3 + [np.r_[-1, np.arange(1, 50)]])},
        {"sample_seeds_target": np.zeros(4, dtype=np.int64)},
    ],
)
def test_update_rejects_bad_inputs(change: dict[str, np.ndarray]) -> None:
    inputs = generation_inputs(7) | change
    with pytest.raises(ValueError):
        cem.update(random_state(7, 1.0), **inputs)


def test_permutation_check_accepts_exactly_the_permutations() -> None:
    rng = np.random.default_rng(3)
    rows = np.stack([rng.permutation(50) for _ in range(4)])
    assert cem._rows_are_permutations(rows)
    for value in (-1, 50, int(rows[2, 7])):
        broken = rows.copy()
        broken[2, 3] = value if value != broken[2, 3] else broken[2, 4]
        assert not cem._rows_are_permutations(broken)


def test_state_rejects_wrong_shapes() -> None:
    state = random_state(8, 1.0)
    with pytest.raises(ValueError):
        cem.CemState(
            state.target_alpha, state.target_alpha, state.move_policies, state.target_policies
        )
