"""Paired comparisons of converged scores for ``bfc-results compare`` (docs/design.md §5.3).

Two sets of runs are paired by seed: run (variant V, seed s) of the first against run (variant
W, seed s) of the baseline, from the same database or from another one (the same sweep with
another sensing mode, for example). A pair's difference is first minus baseline, of converged
scores (the mean logged score over a run's last 250 generations, method §5). The comparison reports
the mean difference with a 95 % t interval over the pairs (statistics.py), how many pairs went each
way, and two-sided p-values of a paired t test and a Wilcoxon signed-rank test. Seeds present
on one side only are left out and counted.

With runs of several experiment parameters, a run is paired only with a run of the same
parameters (and seed): each group of the first side (variant and the parameters, grouping.py)
with the baseline's group of the same parameters, labelled by the parameters that differ among
the runs of both sides (``bidi_ens_td_lambda coupling=3``). ``where`` selects runs on both sides.

``baseline_where`` (``--baseline-where``) pairs arms across parameter values instead: the
baseline's runs have those settings (``cem.population=50``, against the first side's
``--where cem.population=30``), and a group is paired with the baseline's group that matches
it in every other parameter that varies, seed by seed; a parameter that the crossed ones
determine on each side (a reinserted count linked to the population) goes with them. The
labels name both sides' settings (``bidi_ens_td_lambda population=30 reinserted=22`` against
``bidi_ens_td_lambda population=50 reinserted=37``).

Two sides that select the same runs (the same database, variant and settings) are refused
(SelfComparisonError), rather than reported as differences of 0.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from bfc.common.errors import BfcError
from bfc.coordinator.results.grouping import (
    PARAMETER_KEYS,
    RUN_KEYS,
    RunGroup,
    differing_keys,
    group_runs,
    make_label,
    selected_runs,
)
from bfc.coordinator.results.statistics import format_p, mean_and_se, paired_tests, t_interval
from bfc.coordinator.results.table import format_interval
from bfc.coordinator.store.reads import ResultsReader


class AmbiguousRunsError(BfcError):
    """A (variant, seed) has several runs on one side, so pairing by seed is not defined."""


class SelfComparisonError(BfcError):
    """The two sides select the same runs: every difference would be 0 by construction."""


def _runs(db: ResultsReader, include_unfinished: bool, where: dict[str, Any] | None
          ) -> list[dict[str, Any]]:
    """The runs that have a score (and are completed, unless ``include_unfinished``)."""
    return selected_runs(db, where, lambda row: row["converged_score"] is not None
                         and (include_unfinished or row["status"] == "completed"))


def _seeds(group: RunGroup, side: str) -> dict[int, dict[str, Any]]:
    """seed -> the group's run of that seed; AmbiguousRunsError if a seed has two."""
    seeds: dict[int, dict[str, Any]] = {}
    for row in group.runs:
        if row["seed"] in seeds:
            raise AmbiguousRunsError(
                f"the {side} has more than one run of {group.label} with seed "
                f"{row['seed']}; pairing by seed needs one run per (variant, parameters, "
                "seed): compare separate databases, or select with --where"
            )
        seeds[row["seed"]] = row
    return seeds


def _identity(variant: str, settings: dict[str, Any], keys: Sequence[str]
              ) -> tuple[str, tuple[Any, ...]]:
    return variant, tuple(settings[key] for key in keys)


def same_selection(same_database: bool, variant: str | None, baseline_variant: str | None,
                   where: dict[str, Any], baseline_where: dict[str, Any]) -> bool:
    """Whether the two sides are one selection: the same database, the same variant (none
    given for the baseline means the first side's) and the same settings selected."""
    return (same_database and baseline_variant in (None, variant)
            and {**where, **baseline_where} == where)


def compare_rows(
    db: ResultsReader,
    baseline_db: ResultsReader | None = None,
    variant: str | None = None,
    baseline_variant: str | None = None,
    include_unfinished: bool = False,
    where: dict[str, Any] | None = None,
    baseline_where: dict[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """One dict per compared pair of groups, in Table 1 order.

    Without ``baseline_variant`` every variant is compared with the same variant of the
    baseline (``baseline_db``, else ``db`` itself); with it, ``variant`` (required then) is
    compared with ``baseline_variant``. ``where`` selects the runs of both sides;
    ``baseline_where`` overrides it for the baseline (``cem.population=50`` against the first
    side's ``cem.population=30``). A group is paired with the baseline's group of the same
    parameters, but those ``baseline_where`` names and those they determine (:func:`linked_keys`).
    Where the baseline is ``db`` itself, a
    group whose pairs would each be a run with itself is left out; SelfComparisonError if no
    other group is left, or if the two sides are one selection (:func:`same_selection`).
    """
    if baseline_variant is not None and variant is None:
        raise ValueError("a baseline variant needs a variant to compare with it")
    where, baseline_where = where or {}, baseline_where or {}
    same_database = baseline_db is None or _same_file(db, baseline_db)
    if same_selection(same_database, variant, baseline_variant, where, baseline_where):
        raise SelfComparisonError(_SELF_COMPARISON)
    first_runs = _runs(db, include_unfinished, where)
    baseline_runs = _runs(baseline_db if baseline_db is not None else db, include_unfinished,
                          {**where, **baseline_where})
    differing = differing_keys([run["settings"] for run in first_runs + baseline_runs],
                               PARAMETER_KEYS)
    # a run-level setting the baseline is chosen by is named in both sides' labels
    crossed = [key for key in RUN_KEYS if key in baseline_where and key != "sensing"]
    shown = [*crossed, *differing]
    linked = linked_keys([first_runs, baseline_runs], list(baseline_where))
    matched = [key for key in PARAMETER_KEYS if key not in baseline_where and key not in linked]
    first_groups = group_runs(first_runs, PARAMETER_KEYS, differing)
    first = [(group, _seeds(group, "database")) for group in first_groups]
    baseline = {_identity(group.variant, group.settings, matched): (group, _seeds(
        group, "baseline database" if baseline_db is not None else "baseline"))
        for group in group_runs(baseline_runs, PARAMETER_KEYS, differing)}
    rows, left_out = [], 0
    for group, ours in first:
        if variant is not None and group.variant != variant:
            continue
        baseline_name = baseline_variant or group.variant
        found = baseline.get(_identity(baseline_name, group.settings, matched))
        if found is None:
            continue
        their_group, theirs = found
        seeds = sorted(set(ours) & set(theirs))
        if not seeds:
            continue
        if same_database and all(ours[seed]["run_id"] == theirs[seed]["run_id"]
                                 for seed in seeds):
            left_out += 1  # each pair a run with itself
            continue
        rows.append(_row(group, their_group, ours, theirs, seeds, shown))
    if left_out and not rows:
        raise SelfComparisonError(_SELF_COMPARISON)
    return rows


def linked_keys(sides: list[list[dict[str, Any]]], crossed: list[str]) -> set[str]:
    """The parameters that ``crossed`` (the --baseline-where keys) determine: those with one
    value among the runs of each side that share the crossed keys' values (a reinserted count
    linked to the population, cem.reinserted 22 at population 30 and 37 at 50). They go with
    the crossed keys and are not matched; none without crossed keys."""
    if not crossed:
        return set()
    values: dict[tuple[int, tuple[Any, ...]], dict[str, set[Any]]] = {}
    for index, runs in enumerate(sides):
        for run in runs:
            settings = run["settings"]
            found = values.setdefault((index, tuple(settings[key] for key in crossed)), {})
            for key in PARAMETER_KEYS:
                found.setdefault(key, set()).add(settings[key])
    return {key for key in PARAMETER_KEYS
            if all(len(found[key]) == 1 for found in values.values())}


_SELF_COMPARISON = ("the two sides select the same runs, so every difference is 0; compare "
                    "with another variant (--baseline-variant), other settings "
                    "(--baseline-where KEY=VALUE) or another database (--baseline-db)")


def _same_file(db: ResultsReader, other: ResultsReader) -> bool:
    try:
        return Path(db.path).samefile(other.path)
    except OSError:
        return False


def _row(group: RunGroup, their_group: RunGroup, ours: dict[int, dict[str, Any]],
         theirs: dict[int, dict[str, Any]], seeds: list[int], shown: Sequence[str]
         ) -> dict[str, Any]:
    """The comparison of two paired groups, over their common ``seeds``."""
    differences = [ours[seed]["converged_score"] - theirs[seed]["converged_score"]
                   for seed in seeds]
    mean, half = t_interval(differences)
    tests = paired_tests(differences)
    return {
        "variant": group.variant,
        "baseline_variant": their_group.variant,
        "label": make_label(group.variant, group.settings, shown),
        "baseline_label": make_label(their_group.variant, their_group.settings, shown),
        "parameters": group.parameters,
        "baseline_parameters": their_group.parameters,
        "sensing": sorted({ours[seed]["sensing"] for seed in seeds}),
        "baseline_sensing": sorted({theirs[seed]["sensing"] for seed in seeds}),
        "pairs": len(seeds),
        "seeds": seeds,
        "run_ids": [ours[seed]["run_id"] for seed in seeds],
        "baseline_run_ids": [theirs[seed]["run_id"] for seed in seeds],
        "unpaired": len(set(ours) ^ set(theirs)),
        "mean": mean_and_se([ours[seed]["converged_score"] for seed in seeds])[0],
        "baseline_mean": mean_and_se([theirs[seed]["converged_score"] for seed in seeds])[0],
        "difference_mean": mean,
        "difference_ci95": half,
        "difference_ci95_method": "t",
        "paired_t_p": tests["t_p"],
        "wilcoxon_p": tests["wilcoxon_p"],
        "higher": sum(difference > 0 for difference in differences),
        "lower": sum(difference < 0 for difference in differences),
    }


def markdown(rows: list[dict[str, Any]]) -> str:
    """The comparison as GitHub Markdown."""
    lines = [
        "| variant | baseline | pairs | mean | baseline mean | difference (± 95 % t) |"
        " higher / lower | paired t p | Wilcoxon p |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for row in rows:
        lines.append(
            f"| `{row['label']}` ({', '.join(row['sensing'])}) "
            f"| `{row['baseline_label']}` ({', '.join(row['baseline_sensing'])}) "
            f"| {row['pairs']} | {row['mean']:.2f} | {row['baseline_mean']:.2f} "
            f"| {format_interval(row['difference_mean'], row['difference_ci95'])} "
            f"| {row['higher']} / {row['lower']} | {format_p(row['paired_t_p'])} "
            f"| {format_p(row['wilcoxon_p'])} |"
        )
    return "\n".join(lines) + "\n"
