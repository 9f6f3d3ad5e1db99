"""The study options of ``bfc-results table`` and ``compare`` (docs/method.md §9): show the
decisions of a study that decided its seeds, or apply a decision rule to any finished runs.
"""

from __future__ import annotations

from typing import Annotated, Any

import typer
from rich import box
from rich.console import Console
from rich.table import Table

from bfc.coordinator.results.decisions import StudyDesignError
from bfc.coordinator.results.grouping import selected_runs
from bfc.coordinator.results.sequences import DecideRule, first_decision, sequence, state_text
from bfc.coordinator.results.study_table import (
    decision_rows,
    design_for,
    interval_text,
    markdown_decisions,
    parse_rounds,
    print_decisions,
    print_rounds,
    stored_design,
)
from bfc.coordinator.results.values import json_text

SequencesOption = Annotated[bool, typer.Option(
    "--sequences", help="Show each comparison's anytime-valid confidence sequence and "
    "decision (docs/method.md §9): a study's own design, or the options below for any runs.")]
DecideBaselineOption = Annotated[str | None, typer.Option(
    "--decide-baseline", metavar="ARM", help="With --sequences: the baseline, a variant or a "
    "setting such as cem.population=50 (default: the study's, else every pair of arms).")]
AlphaOption = Annotated[float | None, typer.Option(
    "--alpha", help="With --sequences: the error level per comparison (default 0.05).")]
MinEffectOption = Annotated[float | None, typer.Option(
    "--min-effect", help="With --sequences: the smallest difference that matters (default 0).")]
EffectSizeOption = Annotated[float | None, typer.Option(
    "--effect-size", help="With --sequences: the standardised effect the sequence is tuned "
    "for (default 1).")]
RoundsOption = Annotated[str | None, typer.Option(
    "--rounds", metavar="COUNTS", help="With --sequences: the seed counts at which to decide, "
    "e.g. 3,5,7,9,10 (default: the study's rounds, else every count from 2).")]


def _design(database, runs, options: tuple):
    baseline, alpha, min_effect, effect_size, rounds = options
    stored = stored_design(database)
    base = stored.rule if stored is not None else DecideRule()
    try:
        rule = DecideRule(alpha=base.alpha if alpha is None else alpha,
                          min_effect=base.min_effect if min_effect is None else min_effect,
                          effect_size=base.effect_size if effect_size is None else effect_size)
        chosen = parse_rounds(rounds)
    except ValueError as error:
        raise typer.BadParameter(str(error)) from None
    return design_for(database, runs, baseline, rule, chosen), stored is not None and not any(
        value is not None for value in options)


def show_sequences(database, where: dict[str, Any], options: tuple, form: str,
                   console: Console) -> None:
    """``table --sequences``: the decisions alone, as a table, Markdown or JSON."""
    runs = selected_runs(database, where)
    design, stored = _design(database, runs, options)
    try:
        rows = decision_rows(database, design, where)
    except StudyDesignError as error:
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(2) from None
    if form == "json":
        typer.echo(json_text({"design": design.as_json(), "rounds": design.rounds,
                              "stored": stored, "comparisons": rows}))
    elif form == "markdown":
        typer.echo(markdown_decisions(rows, design, stored), nl=False)
    else:
        if not rows:
            typer.echo("no comparison: the runs have a single arm", err=True)
            raise typer.Exit(1)
        print_decisions(rows, design, stored, console)


def show_stored_study(database, where: dict[str, Any], console: Console) -> None:
    """Below ``table``: the decisions of the database's study, if it holds one."""
    design = stored_design(database)
    if design is None:
        return
    try:
        rows = decision_rows(database, design, where)
    except StudyDesignError:
        return  # (a --where that leaves the baseline out: the table alone)
    if rows:
        console.print()
        print_decisions(rows, design, True, console)


def add_sequences(rows: list[dict[str, Any]], database, baseline_database,
                  options: tuple) -> None:
    """``compare --sequences``: each compared pair of groups gains its ``sequence`` (the
    point at each round, over its seeds in order) and its ``decision`` (the first decided
    round's point, else the last), under the rule of ``options`` (alpha, min_effect,
    effect_size, rounds)."""
    alpha, min_effect, effect_size, rounds = options
    try:
        rule = DecideRule(alpha=0.05 if alpha is None else alpha,
                          min_effect=0.0 if min_effect is None else min_effect,
                          effect_size=1.0 if effect_size is None else effect_size)
        chosen = parse_rounds(rounds)
    except ValueError as error:
        raise typer.BadParameter(str(error)) from None
    scores = {run["run_id"]: run["converged_score"] for run in database.run_summaries()}
    theirs = scores if baseline_database is None else {
        run["run_id"]: run["converged_score"] for run in baseline_database.run_summaries()}
    for row in rows:
        differences = [scores[ours] - theirs[base] for ours, base
                       in zip(row["run_ids"], row["baseline_run_ids"], strict=True)]
        counts = [count for count in (chosen or range(2, len(differences) + 1))
                  if count <= len(differences)]
        points = sequence(differences, rule, counts)
        decided = first_decision(differences, rule, counts) if counts else None
        row["sequence_rule"] = {"alpha": rule.alpha, "min_effect": rule.min_effect,
                                "effect_size": rule.effect_size, "rounds": counts}
        row["sequence"] = [point.as_json() for point in points]
        row["decision"] = None if decided is None else {
            **decided.as_json(), "text": state_text(decided.state, row["label"],
                                                    row["baseline_label"])}


def print_compared_sequences(rows: list[dict[str, Any]], console: Console) -> None:
    """``compare --sequences`` in the terminal: each pair's decision and rounds."""
    rule = rows[0]["sequence_rule"]
    console.print(f"paired by seed, first minus baseline; anytime-valid 95 % confidence "
                  f"sequences: alpha {rule['alpha']:g}, smallest effect "
                  f"{rule['min_effect']:g}, effect size {rule['effect_size']:g} "
                  "(docs/method.md §9)", markup=False, highlight=False)
    table = Table(box=box.SIMPLE_HEAD, pad_edge=False, show_edge=False)
    for name, justify in (("first", "left"), ("baseline", "left"), ("pairs", "right"),
                          ("difference", "right"), ("decision", "left"),
                          ("at seeds", "right"), ("interval", "right")):
        table.add_column(name, justify=justify, overflow="fold",  # type: ignore[arg-type]
                         no_wrap=name in ("first", "baseline", "interval"))
    for row in rows:
        decided = row["decision"]
        table.add_row(row["label"], row["baseline_label"], str(row["pairs"]),
                      f"{row['difference_mean']:+.2f}",
                      decided["text"] if decided else "-",
                      str(decided["pairs"]) if decided else "-", interval_text(decided))
    console.print(table)
    print_rounds([(row["label"], row["baseline_label"], row["sequence"]) for row in rows],
                 console)
