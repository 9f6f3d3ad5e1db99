"""The Table 1 layout of ``bfc-results table`` (SPEC 5), beside the paper's figures.

A run's converged score is the mean logged score over its last 250 generations; a variant's is
the mean over its completed runs, with a 95 % half-width of 1.96 x sample SD / sqrt(n). The
second score is the final evaluation: each run's mean G over teams sampled from its final
distributions, summarised over runs the same way.

The paper's rows come first, in Table 1 order; the variants that are not paper rows (``in_paper``
False: ``trajwise_kalman``, or names from other versions) follow, with no paper figures.
"""

from __future__ import annotations

import math
from typing import Any

from bfc.coordinator.critics import VARIANTS, table_rank
from bfc.coordinator.store.queries import ResultsReader


def mean_and_half_width(values: list[float]) -> tuple[float | None, float | None]:
    """(mean, 1.96 * sample SD / sqrt(n)); the half-width is None for fewer than 2 values."""
    if not values:
        return None, None
    n = len(values)
    mean = math.fsum(values) / n
    if n < 2:
        return mean, None
    variance = math.fsum((value - mean) ** 2 for value in values) / (n - 1)
    return mean, 1.96 * math.sqrt(variance) / math.sqrt(n)


def table_rows(
    db: ResultsReader, sensing: str | None = None, include_unfinished: bool = False
) -> list[dict[str, Any]]:
    """One dict per (variant, sensing) that has runs: Table 1 order, then the extras."""
    summaries = [
        row
        for row in db.run_summaries()
        if (include_unfinished or row["status"] == "completed")
        and (sensing is None or row["sensing"] == sensing)
    ]
    evaluations = db.evaluation_means()
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for row in summaries:
        groups.setdefault((row["variant"], row["sensing"]), []).append(row)
    rows = []
    for (variant, sensing_name), runs in sorted(
        groups.items(), key=lambda item: (table_rank(item[0][0]), item[0])
    ):
        scores = [run["converged_score"] for run in runs if run["converged_score"] is not None]
        evaluated = [evaluations[run["run_id"]] for run in runs if run["run_id"] in evaluations]
        converged_mean, converged_ci95 = mean_and_half_width(scores)
        evaluation_mean, evaluation_ci95 = mean_and_half_width(evaluated)
        paper_row, (paper_mean, paper_ci95) = None, (None, None)
        spec = VARIANTS.get(variant)
        if spec is not None and spec.paper_score is not None:
            paper_row, (paper_mean, paper_ci95) = spec.paper_row, spec.paper_score
        rows.append(
            {
                "variant": variant,
                "in_paper": paper_row is not None,
                "paper_row": paper_row,
                "sensing": sensing_name,
                "runs": len(runs),
                "seeds": sorted(run["seed"] for run in runs),
                "generations": min(run["generations"] for run in runs),
                "converged_mean": converged_mean,
                "converged_ci95": converged_ci95,
                "evaluation_runs": len(evaluated),
                "evaluation_mean": evaluation_mean,
                "evaluation_ci95": evaluation_ci95,
                "paper_mean": paper_mean,
                "paper_ci95": paper_ci95,
                "agrees_with_paper": _overlap(
                    converged_mean, converged_ci95, paper_mean, paper_ci95
                ),
            }
        )
    return rows


def _overlap(
    mean: float | None, half: float | None, paper_mean: float | None, paper_half: float | None
) -> bool | None:
    """Do the two 95 % intervals overlap? None when either is missing."""
    if mean is None or half is None or paper_mean is None or paper_half is None:
        return None
    return abs(mean - paper_mean) <= half + paper_half


def format_interval(mean: float | None, half: float | None, digits: int = 2) -> str:
    if mean is None:
        return "-"
    if half is None:
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} ± {half:.{digits}f}"


def split_rows(
    rows: list[dict[str, Any]],
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """(the paper's rows, the extras), each in table order."""
    return [row for row in rows if row["in_paper"]], [row for row in rows if not row["in_paper"]]


def markdown(rows: list[dict[str, Any]]) -> str:
    """The table as GitHub Markdown: the paper's rows, then, if any ran, a second table of the
    variants that are not in the paper, without the paper's columns."""
    paper, extras = split_rows(rows)
    lines = [
        "| variant | paper row | sensing | runs | converged score | final evaluation | paper |"
        " overlap |",
        "|---|---|---|---:|---:|---:|---:|:---:|",
    ]
    for row in paper:
        overlap = {True: "yes", False: "no", None: "-"}[row["agrees_with_paper"]]
        lines.append(
            f"| `{row['variant']}` | {row['paper_row']} | {row['sensing']} | {row['runs']} "
            f"| {format_interval(row['converged_mean'], row['converged_ci95'])} "
            f"| {format_interval(row['evaluation_mean'], row['evaluation_ci95'])} "
            f"| {format_interval(row['paper_mean'], row['paper_ci95'])} | {overlap} |"
        )
    if extras:
        lines += [
            "",
            "Not in the paper:",
            "",
            "| variant | sensing | runs | converged score | final evaluation |",
            "|---|---|---:|---:|---:|",
        ]
        for row in extras:
            lines.append(
                f"| `{row['variant']}` | {row['sensing']} | {row['runs']} "
                f"| {format_interval(row['converged_mean'], row['converged_ci95'])} "
                f"| {format_interval(row['evaluation_mean'], row['evaluation_ci95'])} |"
            )
    return "\n".join(lines) + "\n"
