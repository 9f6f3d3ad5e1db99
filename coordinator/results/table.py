"""The Table 1 layout of ``bfc-results table`` (method §5), beside the paper's figures.

A run's converged score is the mean logged score over its last 250 generations; a variant's is
the mean over its completed runs of *distinct* seeds (a seed run twice is the same
deterministic result, counted once: the latest run), with a 95 % t interval. The second score
is the final evaluation: each run's mean G over teams sampled from its final distributions,
summarised over runs the same way. Intervals, and the rule for rows that include unfinished
runs (``--include-unfinished``: the label says ``1 of 2 finished``, and a running run has no
converged score before 250 generations), are statistics.py's, stated in docs/method.md §5.2.

Rows are grouped by variant and by every setting that differs among the selected runs
(sensing, generations, experiment parameters; grouping.py), and labelled by the parameters that
differ (``bidi_ens_td_lambda coupling=3``; sensing and generations have columns of their own).
The paper's rows come first, in Table 1 order; the variants that are not paper rows
(``in_paper`` False: ``trajwise_kalman``, or names from other versions) follow in a table of
their own, with no paper figures. The paper's figure, and whether our interval overlaps it, are
shown only for rows whose configuration is the paper's (default parameters, 6000 generations,
published sensing); that comparison uses 1.96 SE on our side too, as the paper's intervals were
made (statistics.OVERLAP_NAME).
"""

from __future__ import annotations

from typing import Any

from bfc.common.constants import DEFAULT_GENERATIONS
from bfc.common.parameters import DEFAULT_PARAMETERS, Parameters
from bfc.coordinator.critics import VARIANTS
from bfc.coordinator.results.grouping import (
    RUN_KEYS,
    common_non_default,
    group_runs,
    selected_runs,
)
from bfc.coordinator.results.statistics import (
    INTERVAL_NAME,
    converged_score,
    finished_note,
    has_converged_window,
    is_finished,
    t_interval,
    z_interval,
)
from bfc.coordinator.results.values import NOT_AVAILABLE, is_number
from bfc.coordinator.store.reads import ResultsReader

#: the paper's configuration, the only one its Table 1 figures can be compared with
PAPER_GENERATIONS = DEFAULT_GENERATIONS
PAPER_SENSING = "published"


def mean_and_half_width(values: list[float]) -> tuple[float | None, float | None]:
    """(mean, 1.96 * sample SD / sqrt(n)): the paper's interval (see stats.z_interval)."""
    return z_interval(values)


def distinct_seeds(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One run per seed (the latest, by run id), ordered by seed."""
    latest: dict[int, dict[str, Any]] = {}
    for run in sorted(runs, key=lambda run: run["run_id"]):
        latest[run["seed"]] = run
    return [latest[seed] for seed in sorted(latest)]


def is_paper_configuration(
    generations: int, sensing: str,
    parameters: Parameters | dict[str, dict[str, Any]] | None = None,
) -> bool:
    """6000 generations, published sensing and the default parameters (None: the default,
    as for a run stored before the parameters were part of its config)."""
    if isinstance(parameters, Parameters):
        parameters = parameters.to_dict()
    return (generations == PAPER_GENERATIONS and sensing == PAPER_SENSING
            and (parameters is None or parameters == DEFAULT_PARAMETERS.to_dict()))


def table_rows(
    db: ResultsReader, sensing: str | None = None, include_unfinished: bool = False,
    where: dict[str, Any] | None = None, variants: list[str] | None = None,
) -> list[dict[str, Any]]:
    """One dict per group of runs (variant and the settings that differ, see grouping.py) that
    has runs: Table 1 order, then the extras. ``where``: only runs of these settings;
    ``variants``: only these variants."""
    summaries = selected_runs(
        db, where,
        lambda row: (include_unfinished or row["status"] == "completed")
        and (sensing is None or row["sensing"] == sensing)
        and (variants is None or row["variant"] in variants),
    )
    evaluations = db.evaluation_means()
    common = common_non_default(summaries)
    rows = []
    for group in group_runs(summaries, unlabelled=RUN_KEYS):
        variant, all_runs = group.variant, group.runs
        sensing_name, planned = group.settings["sensing"], group.settings["generations"]
        runs = distinct_seeds(all_runs)
        finished = sum(is_finished(run) for run in runs)
        scores = [converged_score(run) for run in runs if converged_score(run) is not None]
        note = finished_note(len(runs), finished)
        evaluated = [evaluations[run["run_id"]] for run in runs
                     if evaluations.get(run["run_id"]) is not None]
        converged_mean, converged_t = t_interval(scores)
        _, converged_z = z_interval(scores)
        evaluation_mean, evaluation_t = t_interval(evaluated)
        spec = VARIANTS.get(variant)
        paper_row = spec.paper_row if spec is not None else None
        comparable = is_paper_configuration(planned, sensing_name, group.parameters)
        paper_mean, paper_ci95 = None, None
        if comparable and spec is not None and spec.paper_score is not None:
            paper_mean, paper_ci95 = spec.paper_score
        rows.append(
            {
                "variant": variant,
                "label": f"{group.label} ({note})" if note else group.label,
                "arm": group.label,
                "in_paper": paper_row is not None,
                "paper_row": paper_row,
                "sensing": sensing_name,
                "generations": planned,
                "runs": len(runs),
                "runs_finished": finished,
                "runs_not_converged_yet": sum(not has_converged_window(run) for run in runs),
                "seeds": [run["seed"] for run in runs],
                "duplicate_runs_ignored": len(all_runs) - len(runs),
                "converged_runs": len(scores),
                "scores_left_out": sum(run["converged_left_out"] or 0 for run in runs
                                       if has_converged_window(run)),
                "runs_without_finite_score": sum(1 for run in runs if run["generations"]
                                                 and has_converged_window(run)
                                                 and run["converged_score"] is None),
                "evaluations_left_out": sum(1 for run in runs if run["run_id"] in evaluations
                                            and evaluations[run["run_id"]] is None),
                "converged_mean": converged_mean,
                "converged_ci95": converged_t,
                "converged_ci95_method": "t",
                "converged_se196": converged_z,
                "evaluation_runs": len(evaluated),
                "evaluation_mean": evaluation_mean,
                "evaluation_ci95": evaluation_t,
                "paper_configuration": comparable,
                "paper_mean": paper_mean,
                "paper_ci95": paper_ci95,
                "agrees_with_paper": _overlap(converged_mean, converged_z, paper_mean, paper_ci95),
                "parameters": group.parameters,
                "common_parameters": common,
            }
        )
    return rows


def _overlap(
    mean: float | None, half: float | None, paper_mean: float | None, paper_half: float | None
) -> bool | None:
    """Do the two 1.96 SE intervals overlap? None when either is missing."""
    if mean is None or half is None or paper_mean is None or paper_half is None:
        return None
    return abs(mean - paper_mean) <= half + paper_half


def format_interval(mean: float | None, half: float | None, digits: int = 2) -> str:
    """``mean ± half``; ``-`` without a mean, n/a for a mean that is not finite."""
    if mean is None:
        return "-"
    if not is_number(mean):
        return NOT_AVAILABLE
    if half is None or not is_number(half):
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} ± {half:.{digits}f}"


def left_out_note(rows: list[dict[str, Any]]) -> str | None:
    """One line on the NULL, NaN and infinite values left out of the rows' means, or None."""
    scores = sum(row["scores_left_out"] for row in rows)
    evaluations = sum(row["evaluations_left_out"] for row in rows)
    without = sum(row["runs_without_finite_score"] for row in rows)
    early = sum(row.get("runs_not_converged_yet", 0) for row in rows)
    if not (scores or evaluations or without or early):
        return None
    if not (scores or evaluations or without):
        return (f"note: {early} unfinished run(s) below 250 generations have no converged "
                "score yet")
    parts = [f"{scores} score(s) of the runs' last 250 generations"] if scores else []
    parts += [f"{evaluations} final evaluation(s)"] if evaluations else []
    parts += [f"{without} run(s) without a finite converged score"] if without else []
    return f"note: left out of the means as NULL, NaN or infinite: {', '.join(parts)}"


def split_rows(
    rows: list[dict[str, Any]],
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """(the paper's rows, the extras), each in table order."""
    return [row for row in rows if row["in_paper"]], [row for row in rows if not row["in_paper"]]


def paper_cells(row: dict[str, Any]) -> tuple[str, str]:
    """The paper and overlap cells: blank unless the row has the paper's configuration."""
    if not row["paper_configuration"]:
        return "(not the paper's config)", "-"
    overlap = {True: "yes", False: "no", None: "-"}[row["agrees_with_paper"]]
    ours = format_interval(row["converged_mean"], row["converged_se196"])
    paper = format_interval(row["paper_mean"], row["paper_ci95"])
    return paper, overlap if row["agrees_with_paper"] is None else f"{overlap} ({ours})"


def markdown(rows: list[dict[str, Any]]) -> str:
    """The table as GitHub Markdown: the paper's rows, then, if any ran, a second table of the
    variants that are not in the paper, without the paper's columns."""
    papers, extras = split_rows(rows)
    lines = [
        f"| variant | paper row | sensing | generations | runs | converged (± {INTERVAL_NAME}) "
        f"| final evaluation (± {INTERVAL_NAME}) | paper (± 1.96 SE) "
        "| overlap (ours ± 1.96 SE) |",
        "|---|---|---|---:|---:|---:|---:|---:|:---:|",
    ]
    for row in papers:
        paper, overlap = paper_cells(row)
        lines.append(
            f"| `{row['label']}` | {row['paper_row'] or '-'} | {row['sensing']} "
            f"| {row['generations']} | {row['runs']} "
            f"| {format_interval(row['converged_mean'], row['converged_ci95'])} "
            f"| {format_interval(row['evaluation_mean'], row['evaluation_ci95'])} "
            f"| {paper} | {overlap} |"
        )
    if extras:
        lines += [
            "",
            "Not in the paper:",
            "",
            f"| variant | sensing | generations | runs | converged (± {INTERVAL_NAME}) "
            f"| final evaluation (± {INTERVAL_NAME}) |",
            "|---|---|---:|---:|---:|---:|",
        ]
        for row in extras:
            lines.append(
                f"| `{row['label']}` | {row['sensing']} | {row['generations']} | {row['runs']} "
                f"| {format_interval(row['converged_mean'], row['converged_ci95'])} "
                f"| {format_interval(row['evaluation_mean'], row['evaluation_ci95'])} |"
            )
    return "\n".join(lines) + "\n"
