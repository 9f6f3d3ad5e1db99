"""The ``bfc-results`` commands that set runs side by side: ``compare`` (converged scores
paired by seed, with --sequences their anytime-valid confidence sequences, docs/method.md §9)
and ``diff`` (where two runs part). Registered on cli.py's app by :func:`register`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from bfc.common.errors import BfcError
from bfc.common.version import examples
from bfc.coordinator.results.cli_options import DbOption, JsonOption, WhereOption
from bfc.coordinator.results.cli_options import console as _console
from bfc.coordinator.results.cli_options import one_format as _one_format
from bfc.coordinator.results.cli_options import open_database as _open
from bfc.coordinator.results.opening import fail, where_filters
from bfc.coordinator.results.study_cli import (
    AlphaOption,
    EffectSizeOption,
    MinEffectOption,
    RoundsOption,
    SequencesOption,
)
from bfc.coordinator.results.values import json_text, number

_COMMANDS = []


def _command(epilog: str):
    """Collect a command with its epilog, for :func:`register`."""
    def collect(function):
        _COMMANDS.append((function, epilog))
        return function
    return collect


def _baseline_filters(items: list[str] | None) -> dict:
    """The --baseline-where settings, or a usage error (exit 2) naming the nearest key."""
    from bfc.coordinator.results.grouping import parse_where

    try:
        return parse_where(items, "--baseline-where")
    except ValueError as error:
        raise typer.BadParameter(str(error), param_hint="--baseline-where") from None


@_command(examples(
    "bfc-results compare --db b.db --baseline-db a.db",
    "bfc-results compare --where population=30 --baseline-where population=50"))
def compare(
    db: DbOption = Path("results.db"),
    baseline_db: Annotated[
        Path | None,
        typer.Option(help="Pair with the runs of this database (default: --db itself)."),
    ] = None,
    variant: Annotated[
        str | None, typer.Option(help="Only this variant (required with --baseline-variant).")
    ] = None,
    baseline_variant: Annotated[
        str | None, typer.Option(help="Compare --variant with this variant, seed by seed.")
    ] = None,
    as_json: JsonOption = False,
    markdown: Annotated[bool, typer.Option("--markdown", help="Print GitHub Markdown.")] = False,
    include_unfinished: Annotated[
        bool, typer.Option(help="Count runs that are not completed too.")
    ] = False,
    where: WhereOption = None,
    baseline_where: Annotated[
        list[str] | None,
        typer.Option("--baseline-where", metavar="KEY=VALUE",
                     help="The baseline's runs have this setting instead, e.g. "
                          "cem.population=50 against --where cem.population=30 "
                          "(repeatable); the other settings must match."),
    ] = None,
    sequences: SequencesOption = False,
    alpha: AlphaOption = None,
    min_effect: MinEffectOption = None,
    effect_size: EffectSizeOption = None,
    rounds: RoundsOption = None,
) -> None:
    """Compare converged scores, paired seed by seed.

    Paired differences: one variant against another (--baseline-variant), every variant
    against the same variant in --baseline-db, or against the same variant at other settings
    (--baseline-where); mean ± 95 % t interval of the pairs, with the p-values of a paired t
    test and a Wilcoxon signed-rank test. --where selects both sides' runs. A run with no
    finite converged score (NULL, NaN, +-inf scores) is in no pair. Two sides that select
    the same runs are refused. --sequences adds each pair's anytime-valid confidence
    sequence over the seeds, in seed order, and its decision (docs/method.md §9)."""
    from bfc.coordinator.results import compare as results_compare
    from bfc.coordinator.results.statistics import format_p

    _one_format(as_json, markdown)
    if baseline_db is None and baseline_variant is None and not baseline_where:
        raise typer.BadParameter(
            "give --baseline-db (the same variants in another database), --baseline-variant "
            "or --baseline-where KEY=VALUE",
            param_hint="--baseline-db",
        )
    if baseline_variant is not None and variant is None:
        raise typer.BadParameter("--baseline-variant needs --variant", param_hint="--variant")
    filters = where_filters(where)
    baseline_filters = _baseline_filters(baseline_where)
    database = _open(db)
    baseline = _open(baseline_db) if baseline_db is not None else None
    try:
        rows = results_compare.compare_rows(
            database, baseline, variant, baseline_variant, include_unfinished, filters,
            baseline_filters,
        )
    except BfcError as error:
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(2) from None
    if sequences or any(value is not None for value in (alpha, min_effect, effect_size,
                                                        rounds)):
        from bfc.coordinator.results.study_cli import add_sequences

        add_sequences(rows, database, baseline, (alpha, min_effect, effect_size, rounds))
    if as_json:
        typer.echo(json_text(rows))
        return
    if not rows:
        typer.echo("no runs to pair: no seed is on both sides (try --include-unfinished)",
                   err=True)
        raise typer.Exit(1)
    if markdown:
        typer.echo(results_compare.markdown(rows), nl=False)
        return
    if "decision" in rows[0]:
        from bfc.coordinator.results.study_cli import print_compared_sequences

        print_compared_sequences(rows, _console())
        return
    view = Table(title="converged score, first minus baseline, paired by seed "
                       "(± 95 % t interval; two-sided p-values)")
    for column in ("variant", "baseline", "pairs", "mean", "baseline mean", "difference",
                   "higher / lower", "paired t p", "Wilcoxon p"):
        view.add_column(column, justify="left" if column in ("variant", "baseline") else "right")
    for row in rows:
        view.add_row(
            f"{row['label']} ({', '.join(row['sensing'])})",
            f"{row['baseline_label']} ({', '.join(row['baseline_sensing'])})",
            str(row["pairs"]),
            number(row["mean"]),
            number(row["baseline_mean"]),
            results_compare.format_interval(row["difference_mean"], row["difference_ci95"]),
            f"{row['higher']} / {row['lower']}",
            format_p(row["paired_t_p"]),
            format_p(row["wilcoxon_p"]),
        )
    _console().print(view)


@_command(examples("bfc-results diff 1 2 --db results.db",
                             "bfc-results diff 3 3 --db old.db --db-b new.db --json"))
def diff(
    run_a: Annotated[int, typer.Argument(help="Run A's id (see `bfc-results runs`).")],
    run_b: Annotated[int, typer.Argument(help="Run B's id.")],
    db: DbOption = Path("results.db"),
    db_b: Annotated[
        Path | None, typer.Option("--db-b", help="Run B's database (default: --db).")
    ] = None,
    generation: Annotated[
        int | None, typer.Option(min=0, help="Rebuild to this generation instead of the "
                                             "first whose rows differ.")
    ] = None,
    rebuild: Annotated[
        bool, typer.Option("--rebuild/--no-rebuild",
                           help="Rebuild both runs from their configs (or compare rows only).")
    ] = True,
    as_json: JsonOption = False,
) -> None:
    """Find where two runs part, and in which stage.

    Compares the runs' stored generations rows and final evaluations bit for bit (every
    column but train_seconds: the first generation that differs, and each column's largest
    difference), and their configs. Then rebuilds both from their configs to that generation,
    exactly (docs/method.md §5.4), and names the first stage that differs: the policies, the
    trajectories, a critic's tables or fitness, the CEM state, the logging episode or the row
    (docs/method.md §3). A run whose stored rows this code does not compute is named as such.
    Exit code 0: equal; 1: they differ."""
    from bfc.coordinator.results import diff as results_diff
    from bfc.coordinator.results.diff_output import print_report

    if generation is not None and not rebuild:
        raise typer.BadParameter("--generation needs the rebuild; leave out --no-rebuild",
                                 param_hint="--generation")
    other = db if db_b is None else db_b
    if run_a == run_b and other.resolve() == db.resolve():
        fail(f"run {run_a} of {db} twice: give two runs, or --db-b for run B's database")
    reader_a = _open(db)
    reader_b = reader_a if other.resolve() == db.resolve() else _open(other)
    try:
        sides = (results_diff.load_side(reader_a, run_a, "A"),
                 results_diff.load_side(reader_b, run_b, "B"))
        with results_diff.rebuild_progress(not as_json) as progress:
            report = results_diff.diff_report(*sides, rebuild, generation, progress)
    except BfcError as error:
        fail(str(error))
    if as_json:
        typer.echo(json_text(report))
    else:
        print_report(report, _console())
    raise typer.Exit(0 if report["equal"] else 1)


def register(app: typer.Typer) -> None:
    for function, epilog in _COMMANDS:
        app.command(epilog=epilog)(function)
