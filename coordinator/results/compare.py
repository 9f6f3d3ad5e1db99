"""Paired comparisons of converged scores for ``bfc-results compare`` (DESIGN 5).

Two sets of runs are paired by seed: run (variant V, seed s) of the first against run (variant
W, seed s) of the baseline, from the same database or from another one (the same sweep with
another sensing mode, for example). A pair's difference is first minus baseline, of converged
scores (the mean logged score over a run's last 250 generations, SPEC 5). The comparison reports
the mean difference with a 95 % t interval over the pairs (stats.py), how many pairs went each
way, and two-sided p-values of a paired t test and a Wilcoxon signed-rank test. Seeds present
on one side only are left out and counted.
"""

from __future__ import annotations

from typing import Any

from bfc.common.errors import BfcError
from bfc.coordinator.critics import table_rank
from bfc.coordinator.results.stats import format_p, mean_and_se, paired_tests, t_interval
from bfc.coordinator.results.table import format_interval
from bfc.coordinator.store.queries import ResultsReader


class AmbiguousRunsError(BfcError):
    """A (variant, seed) has several runs on one side, so pairing by seed is not defined."""


def _scores_by_variant(
    db: ResultsReader, include_unfinished: bool, side: str
) -> dict[str, dict[int, tuple[float, str]]]:
    """variant -> seed -> (converged score, sensing) of the runs that have a score."""
    found: dict[str, dict[int, tuple[float, str]]] = {}
    for row in db.run_summaries():
        if row["converged_score"] is None:
            continue
        if not include_unfinished and row["status"] != "completed":
            continue
        seeds = found.setdefault(row["variant"], {})
        if row["seed"] in seeds:
            raise AmbiguousRunsError(
                f"the {side} has more than one run of {row['variant']} with seed {row['seed']}; "
                "pairing by seed needs one run per (variant, seed): compare separate databases"
            )
        seeds[row["seed"]] = (row["converged_score"], row["sensing"])
    return found


def compare_rows(
    db: ResultsReader,
    baseline_db: ResultsReader | None = None,
    variant: str | None = None,
    baseline_variant: str | None = None,
    include_unfinished: bool = False,
) -> list[dict[str, Any]]:
    """One dict per compared pair of variants, in Table 1 order.

    Without ``baseline_variant`` every variant is compared with the same variant of the
    baseline (``baseline_db``, else ``db`` itself, which then compares a variant with itself);
    with it, ``variant`` (required then) is compared with ``baseline_variant``.
    """
    first = _scores_by_variant(db, include_unfinished, "database")
    baseline = (
        _scores_by_variant(baseline_db, include_unfinished, "baseline database")
        if baseline_db is not None
        else first
    )
    if baseline_variant is not None:
        if variant is None:
            raise ValueError("a baseline variant needs a variant to compare with it")
        pairs_of = [(variant, baseline_variant)]
    else:
        names = [variant] if variant is not None else list(first)
        pairs_of = [(name, name) for name in names]
    pairs_of.sort(key=lambda pair: (table_rank(pair[0]), pair))
    rows = []
    for name, baseline_name in pairs_of:
        ours, theirs = first.get(name, {}), baseline.get(baseline_name, {})
        seeds = sorted(set(ours) & set(theirs))
        if not seeds:
            continue
        differences = [ours[seed][0] - theirs[seed][0] for seed in seeds]
        mean, half = t_interval(differences)
        tests = paired_tests(differences)
        rows.append({
            "variant": name,
            "baseline_variant": baseline_name,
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
            f"| `{row['variant']}` ({', '.join(row['sensing'])}) "
            f"| `{row['baseline_variant']}` ({', '.join(row['baseline_sensing'])}) "
            f"| {row['pairs']} | {row['mean']:.2f} | {row['baseline_mean']:.2f} "
            f"| {format_interval(row['difference_mean'], row['difference_ci95'])} "
            f"| {row['higher']} / {row['lower']} | {format_p(row['paired_t_p'])} "
            f"| {format_p(row['wilcoxon_p'])} |"
        )
    return "\n".join(lines) + "\n"
