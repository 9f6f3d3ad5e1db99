"""Non-default configurations (common/parameters.py): the fast domain, CEM and critics equal
their slow references (bit for bit, or to the tolerance of the default-configuration tests),
and whole runs of every variant run and are deterministic."""

from __future__ import annotations

import numpy as np
import pytest

import tests.references.domain as reference_domain
from bfc.common import domain, sensing
from bfc.common.parameters import (
    CemParameters,
    CriticParameters,
    DomainParameters,
    Parameters,
)
from bfc.common.trajectories import Trajectories
from bfc.coordinator.critics import VARIANTS
from bfc.coordinator.critics.critic_tables import named_tables
from bfc.coordinator.run import Run
from bfc.coordinator.run_records import RunConfig
from bfc.coordinator.science import cem
from tests.critics.critic_handle import create_critic
from tests.references import cem as reference_cem
from tests.references.ensemble_critics import VARIANTS as ENSEMBLE_VARIANTS
from tests.references.ensemble_critics import ReferenceEnsembleCritic
from tests.references.plain_critics import ReferencePlainCritic

DOMAINS = {
    "3 rovers, coupling 3": DomainParameters(rovers=3, coupling=3),
    "6x8 grid, 2 POIs, 50 steps": DomainParameters(grid_rows=6, grid_cols=8, pois=2, steps=50),
    "5 rovers, 6 POIs": DomainParameters(rovers=5, pois=6, steps=40),
    "2 rovers on a 3x4 grid, 1 POI": DomainParameters(
        grid_rows=3, grid_cols=4, rovers=2, pois=1, steps=30
    ),
}

#: Whole-run configurations (domains above, small populations so a generation is cheap).
RUNS = {
    "3 rovers, small CEM, q 0.01": Parameters(
        DomainParameters(rovers=3, coupling=3),
        CemParameters(population=20, elites=5, reinserted=10),
        CriticParameters(process_noise=0.01, lambda_constant=50.0),
    ),
    "6x8, 2 POIs, 50 steps, other weights": Parameters(
        DomainParameters(grid_rows=6, grid_cols=8, pois=2, steps=50),
        CemParameters(population=12, elites=6, reinserted=4, kl_weight=3.0, initial_alpha=0.5),
        CriticParameters(measurement_variance=2.0, combined_process_noise=0.005),
    ),
}

SENSING = {"published": 0, "corrected": 1}


def random_populations(rng: np.random.Generator, shape: DomainParameters, policies: int):
    moves = rng.dirichlet(np.ones(5), size=(shape.rovers, policies, shape.observations))
    targets = rng.dirichlet(
        np.ones(shape.target_types), size=(shape.rovers, policies, shape.observations)
    )
    # Some exact zeros, as evolved policies have.
    moves[rng.random(moves.shape) < 0.05] = 0.0
    return moves.astype(np.float32), targets.astype(np.float32)


@pytest.mark.parametrize("mode", list(SENSING))
@pytest.mark.parametrize("name", list(DOMAINS))
def test_rollout_equals_reference(name: str, mode: str) -> None:
    parameters = DOMAINS[name]
    rng = np.random.default_rng([len(name), SENSING[mode]])
    moves, targets = random_populations(rng, parameters, 3)
    episodes = 5
    move_members = rng.integers(0, 3, size=(episodes, parameters.rovers))
    target_members = rng.integers(0, 3, size=(episodes, parameters.rovers))
    seeds = rng.integers(0, 2**64, size=episodes, dtype=np.uint64)
    fast = domain.rollout(moves, targets, move_members, target_members, seeds, SENSING[mode],
                          domain=parameters)
    slow = reference_domain.rollout_reference(
        moves, targets, move_members, target_members, seeds, mode, parameters
    )
    for field in ("obs", "moves", "targets", "rewards"):
        assert np.array_equal(getattr(fast, field), getattr(slow, field)), field
    assert fast.obs.shape == (episodes, parameters.rovers, parameters.steps)
    assert int(fast.targets.max()) < parameters.target_types


def test_coupling_is_read() -> None:
    """Same seeds and policies, coupling 1 against 4: captures only get rarer."""
    easy = DomainParameters(coupling=1)
    hard = DomainParameters(coupling=4)
    rng = np.random.default_rng(3)
    moves, targets = random_populations(rng, easy, 1)
    members = np.zeros((20, 4), np.int64)
    seeds = np.arange(20, dtype=np.uint64)
    scores = [
        domain.rollout(moves, targets, members, members, seeds, 0, domain=d).returns().sum()
        for d in (easy, hard)
    ]
    assert scores[0] > scores[1]


def test_rollout_refuses_shapes_of_another_domain() -> None:
    rng = np.random.default_rng(0)
    moves, targets = random_populations(rng, DomainParameters(), 2)
    members = np.zeros((1, 4), np.int64)
    with pytest.raises(ValueError, match="move_populations must have shape"):
        domain.rollout(moves, targets, members, members, np.zeros(1, np.uint64), 0,
                       domain=DomainParameters(rovers=3))
    with pytest.raises(ValueError, match="domain.coupling"):
        domain.rollout(moves, targets, members, members, np.zeros(1, np.uint64), 0,
                       domain=DomainParameters(coupling=7))


@pytest.mark.parametrize("others", [1, 2, 3, 4, 6])
def test_general_rankings_equal_reference(others: int) -> None:
    """The general ranking functions, including on the method's 3 others where the kernel uses
    the branch-free forms (so both forms meet the same reference)."""
    rng = np.random.default_rng(others)
    rovers = others + 1
    scratch = np.empty((2, others), np.int64)
    for _ in range(300):
        positions = [tuple(int(v) for v in rng.integers(0, 4, size=2)) for _ in range(rovers)]
        rover = int(rng.integers(rovers))
        distances = np.array([reference_domain.manhattan(positions[rover], p) for p in positions])
        previous = rng.choice([j for j in range(rovers) if j != rover], size=others)
        out = np.empty(others, np.int64)
        sensing.published_ranking_any(rover, distances, previous, out, *scratch)
        want = reference_domain.published_ranking(rover, positions, [int(v) for v in previous])
        assert out.tolist() == want
        if others == 3:
            fast = np.empty(3, np.int64)
            sensing.published_ranking(rover, distances, previous, fast)
            assert fast.tolist() == want
        permutation = rng.permutation([j for j in range(rovers) if j != rover])
        sensing.corrected_ranking_any(distances, permutation, out, *scratch)
        want = reference_domain.corrected_ranking(
            rover, positions, [int(v) for v in permutation]
        )
        assert out.tolist() == want
        pois = [tuple(int(v) for v in rng.integers(0, 4, size=2)) for _ in range(others + 1)]
        poi_distances = np.array([reference_domain.manhattan(positions[rover], p) for p in pois])
        previous_slot = int(rng.integers(-1, len(pois)))
        got = sensing.nearest_poi_any(poi_distances, previous_slot)
        expected = reference_domain.nearest_poi(
            positions[rover], pois, None if previous_slot < 0 else previous_slot
        )
        assert got == expected


@pytest.mark.parametrize(
    "parameters",
    [
        (DomainParameters(rovers=3, coupling=3), CemParameters(population=20, elites=5,
                                                               reinserted=10)),
        (DomainParameters(), CemParameters(population=8, elites=8, reinserted=0, kl_weight=0.5,
                                           initial_alpha=2.0)),
        (DomainParameters(rovers=2), CemParameters(population=6, elites=1, reinserted=6)),
    ],
    ids=["3 rovers, P 20, 5 elites, 10 reinserted", "8 elites of 8, none reinserted",
         "2 rovers, every member reinserted"],
)
def test_cem_equals_reference(parameters: tuple[DomainParameters, CemParameters]) -> None:
    shape, cem_parameters = parameters
    rovers, population = shape.rovers, cem_parameters.population
    rng = np.random.default_rng(population)
    move_seeds = rng.integers(0, 2**64, size=rovers, dtype=np.uint64)
    target_seeds = rng.integers(0, 2**64, size=rovers, dtype=np.uint64)
    state = cem.initial_state(move_seeds, target_seeds, shape, cem_parameters)
    for kind, seeds, size in (("move", move_seeds, 5), ("target", target_seeds, rovers)):
        alpha, policies = reference_cem.initial_populations(
            seeds, size, shape.observations, cem_parameters
        )
        assert np.array_equal(getattr(state, f"{kind}_alpha"), alpha)
        assert np.array_equal(getattr(state, f"{kind}_policies"), policies)
    inputs = {
        "move_fitness": rng.normal(size=(population, rovers)).round(1),
        "target_fitness": rng.normal(size=(population, rovers)).round(1),
        "move_order": np.stack([rng.permutation(population) for _ in range(rovers)]),
        "target_order": np.stack([rng.permutation(population) for _ in range(rovers)]),
        "sample_seeds_move": rng.integers(0, 2**64, size=rovers, dtype=np.uint64),
        "sample_seeds_target": rng.integers(0, 2**64, size=rovers, dtype=np.uint64),
    }
    new = cem.update(state, **inputs, cem=cem_parameters)
    survivors = cem_parameters.survivors
    for kind in ("move", "target"):
        for rover in range(rovers):
            alpha, policies = reference_cem.update_population(
                getattr(state, f"{kind}_alpha")[rover],
                getattr(state, f"{kind}_policies")[rover],
                inputs[f"{kind}_fitness"][:, rover],
                inputs[f"{kind}_order"][rover],
                int(inputs[f"sample_seeds_{kind}"][rover]),
                cem_parameters,
            )
            # The tolerances of test_dirichlet_cem.py's default-configuration comparison.
            fast_alpha = getattr(new, f"{kind}_alpha")[rover]
            fast_policies = getattr(new, f"{kind}_policies")[rover]
            assert fast_policies.shape == policies.shape
            assert np.abs(fast_alpha / alpha - 1.0).max() < 1e-12
            assert np.array_equal(fast_policies[:survivors], policies[:survivors])
            fresh = fast_policies[survivors:] - policies[survivors:]
            assert fresh.size == 0 or np.abs(fresh).max() < 1e-12


def test_cem_refuses_another_population() -> None:
    state = cem.initial_state(np.zeros(4, np.uint64), np.ones(4, np.uint64))
    with pytest.raises(ValueError, match="cem.population is 20"):
        cem.update(state, np.zeros((50, 4)), np.zeros((50, 4)), np.zeros((4, 50), np.int64),
                   np.zeros((4, 50), np.int64), np.zeros(4, np.uint64), np.zeros(4, np.uint64),
                   cem=CemParameters(population=20, elites=5, reinserted=10))


def random_trajectories(rng: np.random.Generator, shape: DomainParameters, episodes: int):
    """Random trajectories of ``shape`` on a few keys, so that keys repeat."""
    obs_pool = rng.choice(shape.observations, size=rng.integers(1, 5), replace=False)
    size = (episodes, shape.rovers, shape.steps)
    return Trajectories(
        obs=rng.choice(obs_pool, size=size).astype(np.uint8),
        moves=rng.choice(rng.choice(5, size=2), size=size).astype(np.uint8),
        targets=rng.choice(rng.choice(shape.target_types, size=2), size=size).astype(np.uint8),
        rewards=rng.choice([0, 0, 0, 1, 2], size=(episodes, shape.steps)).astype(np.uint8),
    )


CRITIC_CASES = {
    "3 rovers, q 0.01, lambda c 50": Parameters(
        DomainParameters(rovers=3, coupling=3),
        critic=CriticParameters(process_noise=0.01, lambda_constant=50.0),
    ),
    "6x8, 50 steps, measurement variance 2, combined q 0.005": Parameters(
        DomainParameters(grid_rows=6, grid_cols=8, pois=2, steps=50),
        critic=CriticParameters(measurement_variance=2.0, combined_process_noise=0.005),
    ),
    "5 rovers, 40 steps, measurement variance 0.5": Parameters(
        DomainParameters(rovers=5, pois=6, steps=40),
        critic=CriticParameters(measurement_variance=0.5, process_noise=0.02),
    ),
}
PLAIN_VARIANTS = ["stepwise", "sarsa_td_lambda", "bidi_td_lambda", "trajwise", "trajwise_kalman"]


@pytest.mark.parametrize("case", list(CRITIC_CASES))
@pytest.mark.parametrize("variant", PLAIN_VARIANTS + list(ENSEMBLE_VARIANTS))
def test_critics_equal_reference(variant: str, case: str) -> None:
    parameters = CRITIC_CASES[case]
    shape = parameters.domain
    rng = np.random.default_rng([len(case), len(variant)])
    fast = create_critic(variant, parameters)
    if variant in ENSEMBLE_VARIANTS:
        slow = ReferenceEnsembleCritic(variant, parameters)
    else:
        slow = ReferencePlainCritic(variant, parameters=parameters)
    # The tolerance of the default-configuration comparisons (test_plain_critics.py,
    # test_ensemble_critics.py): the lazy decay rounds differently from the eager one.
    for generation in (0, 1, 3, 40):
        batch = random_trajectories(rng, shape, int(rng.integers(1, 4)))
        for got, want in zip(fast.train_and_score(batch, generation),
                             slow.train_and_score(batch, generation), strict=True):
            assert got.shape == (batch.episodes, shape.rovers)
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    probe = random_trajectories(rng, shape, 2)
    for got, want in zip(fast.evaluate(probe), slow.evaluate(probe), strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_lambda_constant_is_used() -> None:
    parameters = Parameters(critic=CriticParameters(lambda_constant=100.0))
    for name in ("sarsa_td_lambda", "bidi_ens_td_lambda"):
        assert create_critic(name, parameters).lambda_for(100) == 0.5
        assert create_critic(name).lambda_for(100) == 10000.0 / 10100.0
    assert create_critic("bidi_ens_td0", parameters).lambda_for(100) == 0.0


def drive(config: RunConfig) -> tuple[list, Run]:
    """Every step of a run, rolled out in-process with the run's domain."""
    run = Run(1, config)
    records = []
    while not run.finished:
        batch = run.next_batch()
        trajectories = domain.rollout(
            batch.move_populations, batch.target_populations, batch.move_members,
            batch.target_members, batch.seeds, batch.sensing, domain=run.domain,
        )
        record = run.apply(trajectories)
        if record is not None:
            records.append(record)
    return records, run


def deterministic_fields(record) -> tuple:
    return tuple(value for name, value in vars(record).items() if name != "train_seconds")


@pytest.mark.parametrize("configuration", list(RUNS))
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_whole_runs_are_deterministic(variant: str, configuration: str) -> None:
    parameters = RUNS[configuration]
    config = RunConfig(variant, seed=11, sensing=1 if "6x8" in configuration else 0,
                       generations=3, evaluation_episodes=2, parameters=parameters)
    first, run = drive(config)
    second, again = drive(config)
    assert len(first) == 3
    assert [deterministic_fields(r) for r in first] == [deterministic_fields(r) for r in second]
    assert np.array_equal(run.cem_state.move_alpha, again.cem_state.move_alpha)
    assert run.cem_state.move_policies.shape[:2] == (
        parameters.domain.rovers, parameters.cem.population
    )
    assert run.evaluation == again.evaluation
    tables = named_tables(run.variant, parameters, run.critic_tables)
    for name, table in tables.items():
        assert np.array_equal(table, named_tables(again.variant, parameters,
                                                  again.critic_tables)[name]), name
    # A different seed gives a different run (the parameters do not pin the randomness).
    _, other = drive(RunConfig(variant, seed=12, sensing=config.sensing, generations=3,
                               evaluation_episodes=2, parameters=parameters))
    assert not np.array_equal(other.cem_state.move_policies, run.cem_state.move_policies)
