"""The state of a study that decides its seeds (docs/method.md §9), from its runs alone.

A study's *design* is its ``[decide]`` table: the rule (coordinator/results/sequences.py: the
error level, the smallest effect that matters, the effect the sequence is tuned for), the
seed rounds (``start_seeds``, then ``add_seeds`` more per round, up to ``max_seeds``), the
first seed, and the baseline. Its *comparisons* pair arms by seed: each arm against the
baseline arm that has its other settings (a setting the baseline's settings determine, such
as a reinserted count linked to the population, goes with them), or, without a baseline,
every pair of arms.

:func:`study_state` walks each comparison's rounds in order, over the completed runs only: at
round n it needs both arms' runs of the first n seeds; with them it decides
(sequences.decide); a decided comparison stops there. So a comparison's state, and the seeds
each arm needs next, depend only on the runs' scores, never on the order in which they
finished: the scheduler (coordinator/app/seed_decider.py), ``bfc-results table`` and
``compare`` and the page all call this one function.

Pure: run summaries in (grouping.with_settings form), states out.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from bfc.coordinator.results.compare import linked_keys
from bfc.coordinator.results.grouping import (
    PARAMETER_KEYS,
    SETTING_KEYS,
    RunGroup,
    group_runs,
    matches,
    parse_where,
)
from bfc.coordinator.results.sequences import (
    UNDECIDED,
    DecideRule,
    SequencePoint,
    decide,
    seed_rounds,
    state_text,
)


class StudyDesignError(ValueError):
    """A [decide] table that cannot make comparisons: one line naming the fix."""


@dataclass(frozen=True)
class StudyDesign:
    rule: DecideRule
    start_seeds: int = 3
    add_seeds: int = 2
    max_seeds: int = 10
    first_seed: int = 0
    baseline: str | None = None
    #: rounds given one by one (``--rounds 3,5,7,9,10``), in place of the three counts
    given_rounds: tuple[int, ...] = ()

    @property
    def rounds(self) -> list[int]:
        if self.given_rounds:
            return list(self.given_rounds)
        return seed_rounds(self.start_seeds, self.add_seeds, self.max_seeds)

    def as_json(self) -> dict[str, Any]:
        return {"alpha": self.rule.alpha, "min_effect": self.rule.min_effect,
                "effect_size": self.rule.effect_size, "start_seeds": self.start_seeds,
                "add_seeds": self.add_seeds, "max_seeds": self.max_seeds,
                "first_seed": self.first_seed, "baseline": self.baseline}

    @classmethod
    def from_json(cls, body: dict[str, Any]) -> StudyDesign:
        rule = DecideRule(alpha=body["alpha"], min_effect=body["min_effect"],
                          effect_size=body["effect_size"])
        return cls(rule, body["start_seeds"], body["add_seeds"], body["max_seeds"],
                   body["first_seed"], body["baseline"])


def parse_baseline(text: str | None, variants: set[str]) -> dict[str, Any]:
    """``"bidi_ens_td_lambda"``, ``"cem.population=50"`` or both (space-separated) -> the
    settings a baseline arm has, with ``"variant"`` for a variant; {} for no baseline."""
    if text is None or not text.strip():
        return {}
    where: dict[str, Any] = {}
    settings = []
    for token in text.split():
        if "=" in token:
            settings.append(token)
        elif token in variants:
            where["variant"] = token
        else:
            raise StudyDesignError(
                f"decide.baseline {text!r}: {token!r} is neither a variant of the study "
                f"({', '.join(sorted(variants))}) nor KEY=VALUE (e.g. cem.population=50)")
    try:
        where.update(parse_where(settings, "decide.baseline"))
    except ValueError as error:
        raise StudyDesignError(str(error)) from None
    return where


@dataclass
class Comparison:
    """An arm against its baseline arm, and where the study stands on it."""

    arm: RunGroup
    baseline: RunGroup
    #: the point of each round evaluated so far, in order
    points: list[SequencePoint] = field(default_factory=list)
    #: the seeds each arm must have (completed) for the next round; 0 once decided or done
    needs: int = 0

    @property
    def last(self) -> SequencePoint | None:
        return self.points[-1] if self.points else None

    @property
    def state(self) -> str:
        return self.last.state if self.last is not None else UNDECIDED

    @property
    def seeds(self) -> int:
        """The seeds the latest point was computed over (0 before any)."""
        return self.last.pairs if self.last is not None else 0

    def text(self) -> str:
        return state_text(self.state, self.arm.label, self.baseline.label)

    def as_json(self) -> dict[str, Any]:
        return {"arm": self.arm.label, "baseline": self.baseline.label, "state": self.state,
                "seeds": self.seeds, "text": self.text(), "needs": self.needs,
                "points": [point.as_json() for point in self.points]}


def _arm(settings: dict[str, Any], variant: str) -> dict[str, Any]:
    return {"variant": variant, **settings}


def comparisons(groups: list[RunGroup], baseline: dict[str, Any]) -> list[Comparison]:
    """The study's comparisons of ``groups`` (its arms): every pair without a baseline (the
    earlier arm in table order against the later), else each arm against the baseline arm
    with its other settings; StudyDesignError if the baseline matches no arm or an arm has
    no baseline arm."""
    if not baseline:
        return [Comparison(first, second) for index, first in enumerate(groups)
                for second in groups[index + 1:]]
    base = [group for group in groups if matches(_arm(group.settings, group.variant), baseline)]
    if not base:
        raise StudyDesignError(f"decide.baseline matches no arm of the study "
                               f"({', '.join(group.label for group in groups)})")
    crossed = [key for key in baseline if key != "variant"]
    runs = [run for group in groups for run in group.runs]
    linked = linked_keys([runs], crossed) if crossed else set()
    matched = [key for key in SETTING_KEYS if key not in baseline and key not in linked]
    found = []
    for group in groups:
        if group in base:
            continue
        partners = [other for other in base
                    if all(group.settings[key] == other.settings[key] for key in matched)
                    and ("variant" in baseline or other.variant == group.variant)]
        if len(partners) != 1:
            raise StudyDesignError(
                f"decide.baseline: arm {group.label} has {len(partners)} baseline arms with "
                "its other settings; name the baseline by every setting that differs")
        found.append(Comparison(group, partners[0]))
    if not found:
        raise StudyDesignError("decide.baseline matches every arm of the study: there is "
                               "nothing to compare it with")
    return found


def _scores(group: RunGroup) -> dict[int, float]:
    """seed -> converged score, of the group's completed runs (the latest run of a seed)."""
    scores: dict[int, float] = {}
    for run in group.runs:
        if run["status"] == "completed" and run["converged_score"] is not None:
            scores[run["seed"]] = run["converged_score"]
    return scores


def walk(comparison: Comparison, design: StudyDesign) -> Comparison:
    """Evaluate the comparison's rounds in order while both arms have their seeds."""
    ours, theirs = _scores(comparison.arm), _scores(comparison.baseline)
    comparison.points, comparison.needs = [], 0
    for seeds in design.rounds:
        wanted = range(design.first_seed, design.first_seed + seeds)
        if not all(seed in ours and seed in theirs for seed in wanted):
            comparison.needs = seeds
            return comparison
        differences = [ours[seed] - theirs[seed] for seed in wanted]
        point = decide(differences, design.rule)
        comparison.points.append(point)
        if point.state != UNDECIDED:
            return comparison
    return comparison


def study_state(runs: list[dict[str, Any]], design: StudyDesign) -> list[Comparison]:
    """Every comparison of the study of ``runs`` (summaries with settings), walked."""
    groups = group_runs(runs, SETTING_KEYS, None)
    variants = {group.variant for group in groups}
    baseline = parse_baseline(design.baseline, variants)
    return [walk(comparison, design) for comparison in comparisons(groups, baseline)]


def seeds_needed(study: list[Comparison]) -> dict[int, int]:
    """id(arm group) -> the seeds it must have now: the most any of its undecided
    comparisons needs (those decided, or at their last round, need no more)."""
    needed: dict[int, int] = {}
    for comparison in study:
        for group in (comparison.arm, comparison.baseline):
            needed[id(group)] = max(needed.get(id(group), 0), comparison.needs)
    return needed


def finished(study: list[Comparison]) -> bool:
    """Every comparison decided or at its last round."""
    return all(comparison.needs == 0 for comparison in study)


__all__ = ["Comparison", "PARAMETER_KEYS", "StudyDesign", "StudyDesignError", "comparisons",
           "finished", "parse_baseline", "seeds_needed", "study_state", "walk"]
