"""Paired comparisons of converged scores for ``bfc-results compare`` (DESIGN 5).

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
"""

from __future__ import annotations

from typing import Any

from bfc.common.errors import BfcError
from bfc.coordinator.results.grouping import (
    PARAMETER_KEYS,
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


def _runs(db: ResultsReader, include_unfinished: bool, where: dict[str, Any] | None
          ) -> list[dict[str, Any]]:
    """The runs that have a score (and are completed, unless ``include_unfinished``)."""
    return selected_runs(db, where, lambda row: row["converged_score"] is not None
                         and (include_unfinished or row["status"] == "completed"))


def _scores_by_group(groups: list[RunGroup], side: str
                     ) -> dict[tuple[str, tuple[Any, ...]], dict[int, tuple[float, str]]]:
    """(variant, parameter values) -> seed -> (converged score, sensing)."""
    found: dict[tuple[str, tuple[Any, ...]], dict[int, tuple[float, str]]] = {}
    for group in groups:
        seeds = found.setdefault(_identity(group.variant, group), {})
        for row in group.runs:
            if row["seed"] in seeds:
                raise AmbiguousRunsError(
                    f"the {side} has more than one run of {group.label} with seed "
                    f"{row['seed']}; pairing by seed needs one run per (variant, parameters, "
                    "seed): compare separate databases, or select with --where"
                )
            seeds[row["seed"]] = (row["converged_score"], row["sensing"])
    return found


def _identity(variant: str, group: RunGroup) -> tuple[str, tuple[Any, ...]]:
    return variant, tuple(group.settings[key] for key in PARAMETER_KEYS)


def compare_rows(
    db: ResultsReader,
    baseline_db: ResultsReader | None = None,
    variant: str | None = None,
    baseline_variant: str | None = None,
    include_unfinished: bool = False,
    where: dict[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """One dict per compared pair of groups, in Table 1 order.

    Without ``baseline_variant`` every variant is compared with the same variant of the
    baseline (``baseline_db``, else ``db`` itself, which then compares a variant with itself);
    with it, ``variant`` (required then) is compared with ``baseline_variant``; either way,
    runs of the same parameters only.
    """
    if baseline_variant is not None and variant is None:
        raise ValueError("a baseline variant needs a variant to compare with it")
    first_runs = _runs(db, include_unfinished, where)
    baseline_runs = (_runs(baseline_db, include_unfinished, where)
                     if baseline_db is not None else first_runs)
    differing = differing_keys([run["settings"] for run in first_runs + baseline_runs],
                               PARAMETER_KEYS)
    first_groups = group_runs(first_runs, PARAMETER_KEYS, differing)
    first = _scores_by_group(first_groups, "database")
    baseline = (_scores_by_group(group_runs(baseline_runs, PARAMETER_KEYS, differing),
                                 "baseline database")
                if baseline_db is not None else first)
    pairs_of = [(group, group.variant, baseline_variant or group.variant)
                for group in first_groups if variant is None or group.variant == variant]
    rows = []
    for group, name, baseline_name in pairs_of:
        ours = first.get(_identity(name, group), {})
        theirs = baseline.get(_identity(baseline_name, group), {})
        seeds = sorted(set(ours) & set(theirs))
        if not seeds:
            continue
        differences = [ours[seed][0] - theirs[seed][0] for seed in seeds]
        mean, half = t_interval(differences)
        tests = paired_tests(differences)
        rows.append({
            "variant": name,
            "baseline_variant": baseline_name,
            "label": group.label,
            "baseline_label": make_label(baseline_name, group.settings, differing),
            "parameters": group.parameters,
            "sensing": sorted({ours[seed][1] for seed in seeds}),
            "baseline_sensing": sorted({theirs[seed][1] for seed in seeds}),
            "pairs": len(seeds),
            "seeds": seeds,
            "unpaired": len(set(ours) ^ set(theirs)),
            "mean": mean_and_se([ours[seed][0] for seed in seeds])[0],
            "baseline_mean": mean_and_se([theirs[seed][0] for seed in seeds])[0],
            "difference_mean": mean,
            "difference_ci95": half,
            "difference_ci95_method": "t",
            "paired_t_p": tests["t_p"],
            "wilcoxon_p": tests["wilcoxon_p"],
            "higher": sum(difference > 0 for difference in differences),
            "lower": sum(difference < 0 for difference in differences),
        })
    return rows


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
