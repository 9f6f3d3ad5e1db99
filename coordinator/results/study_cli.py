"""The study options of ``bfc-results table`` and ``compare`` (docs/method.md §6): show the
decisions of a study that decided its seeds, or apply a decision rule to any finished runs.
"""

from __future__ import annotations

from typing import Annotated, Any

import typer
from rich.console import Console

from bfc.coordinator.results.decisions import StudyDesignError
from bfc.coordinator.results.grouping import selected_runs
from bfc.coordinator.results.sequences import DecideRule
from bfc.coordinator.results.study_table import (
    decision_rows,
    design_for,
    markdown_decisions,
    parse_rounds,
    print_decisions,
    stored_design,
)
from bfc.coordinator.results.values import json_text

SequencesOption = Annotated[bool, typer.Option(
    "--sequences", help="Show each comparison's anytime-valid confidence sequence and "
    "decision (docs/method.md §6): a study's own design, or the options below for any runs.")]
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
    "--rounds", metavar="N,N,...", help="With --sequences: the seed counts at which to decide, "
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
