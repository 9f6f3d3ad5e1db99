"""A study's comparisons and state from its runs alone (coordinator/results/decisions.py).

Run summaries are built by hand here (the pure core); tests/commands/test_decide_study.py
runs real studies.
"""

from __future__ import annotations

import itertools
import random

import pytest

from bfc.common.arms import DEFAULT_SECTIONS
from bfc.coordinator.results.decisions import (
    StudyDesign,
    StudyDesignError,
    finished,
    seeds_needed,
    study_state,
)
from bfc.coordinator.results.sequences import ABOVE, BELOW, UNDECIDED, DecideRule, decide


def settings(**changes) -> dict:
    flat = {"sensing": "published", "generations": 100}
    for section, values in DEFAULT_SECTIONS.items():
        flat.update({f"{section}.{name}": value for name, value in values.items()})
    flat.update({key.replace("__", "."): value for key, value in changes.items()})
    return flat


def run(run_id: int, variant: str, seed: int, score: float | None, status: str = "completed",
        **changes) -> dict:
    return {"run_id": run_id, "variant": variant, "seed": seed, "status": status,
            "converged_score": score, "settings": settings(**changes)}


def design(baseline: str | None = "stepwise", start: int = 3, add: int = 2, most: int = 7,
           **rule) -> StudyDesign:
    return StudyDesign(DecideRule(**rule), start, add, most, 0, baseline)


def arm_runs(variant: str, scores: list[float], first_id: int, **changes) -> list[dict]:
    return [run(first_id + seed, variant, seed, score, **changes)
            for seed, score in enumerate(scores)]


def test_each_arm_is_compared_with_the_baseline_variant() -> None:
    runs = (arm_runs("stepwise", [1.0, 2.0, 3.0], 0) + arm_runs("no_critic", [1.0] * 3, 10)
            + arm_runs("trajwise", [1.0] * 3, 20))
    study = study_state(runs, design())
    assert [(c.arm.label, c.baseline.label) for c in study] == [
        ("trajwise", "stepwise"), ("no_critic", "stepwise")]


def test_without_a_baseline_every_pair_is_compared() -> None:
    runs = (arm_runs("stepwise", [1.0] * 3, 0) + arm_runs("no_critic", [1.0] * 3, 10)
            + arm_runs("trajwise", [1.0] * 3, 20))
    study = study_state(runs, design(baseline=None))
    assert len(study) == 3
    assert {(c.arm.variant, c.baseline.variant) for c in study} == set(
        itertools.combinations(["stepwise", "trajwise", "no_critic"], 2))


def test_a_grid_baseline_pairs_arms_of_the_same_variant_and_links_go_with_it() -> None:
    runs = []
    for index, (variant, population, reinserted) in enumerate(itertools.product(
            ["stepwise", "no_critic"], [30, 50], [None])):
        reinserted = 3 * population // 4
        runs += arm_runs(variant, [1.0, 2.0, 3.0], 10 * index, cem__population=population,
                         cem__reinserted=reinserted)
    study = study_state(runs, design(baseline="cem.population=50"))
    pairs = {(c.arm.variant, c.arm.settings["cem.population"], c.baseline.variant,
              c.baseline.settings["cem.population"]) for c in study}
    assert pairs == {("stepwise", 30, "stepwise", 50), ("no_critic", 30, "no_critic", 50)}


@pytest.mark.parametrize(("baseline", "words"), [
    ("sarsa_td_lambda", "neither a variant of the study"),
    ("domain.coupling=5", "matches no arm"),
    ("cem.populations=50", "unknown key"),
])
def test_a_baseline_that_makes_no_comparison_is_refused_naming_why(baseline, words) -> None:
    runs = arm_runs("stepwise", [1.0] * 3, 0) + arm_runs("no_critic", [1.0] * 3, 10)
    with pytest.raises(StudyDesignError, match=words):
        study_state(runs, design(baseline=baseline))


def test_rounds_are_walked_in_order_and_a_decision_stops_the_comparison() -> None:
    base = [1.0, 1.1, 0.9, 1.0, 1.05, 0.95, 1.0]
    better = [value + 3.0 + 0.1 * (seed % 2) for seed, value in enumerate(base)]
    runs = arm_runs("stepwise", base, 0) + arm_runs("no_critic", better, 10)
    (comparison,) = study_state(runs, design())
    differences = [b - a for a, b in zip(base, better, strict=True)]
    expected = [decide(differences[:count], DecideRule()) for count in (3, 5)]
    assert comparison.points == [point for point in expected][:len(comparison.points)]
    assert comparison.points[0].state == UNDECIDED  # 3 seeds cannot bound it at effect 1
    assert comparison.state == ABOVE and comparison.seeds == 5 and comparison.needs == 0
    assert finished([comparison])


def test_a_round_waits_for_every_seed_of_both_arms_and_says_what_it_needs() -> None:
    runs = (arm_runs("stepwise", [1.0, 1.2, 0.8], 0)
            + arm_runs("no_critic", [0.1, 0.2], 10)
            + [run(12, "no_critic", 2, None, status="running")])
    (comparison,) = study_state(runs, design())
    assert comparison.points == [] and comparison.needs == 3
    assert set(seeds_needed([comparison]).values()) == {3}
    assert not finished([comparison])


def test_an_undecided_comparison_needs_the_next_round_and_stops_at_the_last() -> None:
    noisy = [1.0, -1.0, 0.5, -0.5, 0.2, -0.2, 0.1]
    runs = arm_runs("stepwise", [0.0] * 7, 0) + arm_runs("no_critic", noisy[:5], 10)
    (comparison,) = study_state(runs, design())
    assert [point.pairs for point in comparison.points] == [3, 5]
    assert comparison.needs == 7
    runs += arm_runs("no_critic", noisy, 10)[5:]
    (comparison,) = study_state(runs, design())
    assert [point.pairs for point in comparison.points] == [3, 5, 7]
    assert comparison.state == UNDECIDED and comparison.needs == 0 and finished([comparison])


def test_the_state_depends_on_the_scores_only_not_on_the_order_runs_arrive() -> None:
    generator = random.Random(7)
    runs = (arm_runs("stepwise", [generator.gauss(2, 0.3) for _ in range(7)], 0)
            + arm_runs("no_critic", [generator.gauss(0, 0.3) for _ in range(7)], 10)
            + arm_runs("trajwise", [generator.gauss(2, 0.3) for _ in range(5)], 20))
    first = [comparison.as_json() for comparison in study_state(runs, design())]
    for _ in range(20):
        shuffled = runs[:]
        generator.shuffle(shuffled)
        assert [comparison.as_json() for comparison in study_state(shuffled, design())] == first
    states = {row["arm"]: row["state"] for row in first}
    assert states["no_critic"] == BELOW


def test_design_json_round_trips() -> None:
    chosen = design(alpha=0.1, min_effect=0.5, effect_size=2.0)
    assert StudyDesign.from_json(chosen.as_json()) == chosen
    assert chosen.rounds == [3, 5, 7]
