"""``bfc-results``: query what was run (docs/design.md §5.3). Read-only."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from bfc.common.errors import BfcError
from bfc.common.version import examples, version_option
from bfc.coordinator.results.opening import (
    ReadingCommands,
    check_out,
    chosen_variants,
    fail,
    open_reader,
    where_filters,
)
from bfc.coordinator.results.study_cli import (
    AlphaOption,
    DecideBaselineOption,
    EffectSizeOption,
    MinEffectOption,
    RoundsOption,
    SequencesOption,
)
from bfc.coordinator.results.values import json_text, left_out_note, number
from bfc.coordinator.store.reads import ResultsReader

app = typer.Typer(help="Query the results database of bfc.", no_args_is_help=True,
                  cls=ReadingCommands, rich_markup_mode=None)
VersionOption = version_option("bfc-results")


@app.callback()
def _main(version: VersionOption = False) -> None:
    """Query the results database of bfc."""


def _one_format(as_json: bool, markdown: bool) -> None:
    if as_json and markdown:
        raise typer.BadParameter("--json and --markdown exclude each other; choose one",
                                 param_hint="--json / --markdown")

DbOption = Annotated[Path, typer.Option(help="Results database (SQLite).")]
WhereOption = Annotated[
    list[str] | None,
    typer.Option("--where", metavar="KEY=VALUE",
                 help="Only runs with this setting, e.g. domain.coupling=3 or "
                      "sensing=corrected (repeatable; all must hold)."),
]


JsonOption = Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")]


def _open(db: Path) -> ResultsReader:
    """The database, read-only; a clear error and exit 2 if it cannot be read."""
    return open_reader(db)


def _note(text: str | None) -> None:
    if text:
        typer.echo(text, err=True)


def _console() -> Console:
    """A terminal's own width; wide enough for whole rows when piped."""
    console = Console()
    return console if console.is_terminal else Console(width=200)


@app.command(epilog=examples("bfc-results runs --db results.db", "bfc-results runs --json"))
def runs(
    db: DbOption = Path("results.db"),
    as_json: JsonOption = False,
    markdown: Annotated[bool, typer.Option("--markdown", help="Print GitHub Markdown.")] = False,
    where: WhereOption = None,
) -> None:
    """List the runs with their status and converged score.

    Each row: variant (with the parameters that differ among the runs listed, as in
    `table`), seed, sensing, status, generations done, converged score (the mean of the
    finite scores of the last 250 generations: NULL, NaN and +-inf ones are left out, and
    n/a means none is finite). --json adds each run's arm (its variant and every setting
    that differs among the database's runs) and its stored config."""
    from bfc.coordinator.results.grouping import run_listing

    _one_format(as_json, markdown)
    filters = where_filters(where)
    database = _open(db)
    rows = run_listing(database, filters)
    if as_json:
        provenance = database.experiment_provenance()
        for row in rows:
            row.update(provenance.get(row["experiment_id"], {}))
            del row["settings"], row["label"]
        typer.echo(json_text(rows))
        return
    columns = ("run", "variant", "seed", "sensing", "status", "generations", "converged")
    cells = [(str(row["run_id"]), row["label"], str(row["seed"]), row["sensing"],
              row["status"], f"{row['generations']}/{row['generations_planned']}",
              number(row["converged_score"], 3) if row["generations"] else "-")
             for row in rows]
    if markdown:
        lines = ["| " + " | ".join(columns) + " |", "|---:|---|---:|---|---|---:|---:|"]
        lines += ["| " + " | ".join(row) + " |" for row in cells]
        typer.echo("\n".join(lines))
    else:
        table = Table(title=f"runs in {db}")
        for column in columns:
            table.add_column(column, justify="right" if column in ("run", "seed") else "left")
        for row in cells:
            table.add_row(*row)
        _console().print(table)
    _note(left_out_note(rows))


@app.command(epilog=examples("bfc-results generations 1 --every 100",
                             "bfc-results generations 1 --last 10 --csv"))
def generations(
    run_id: Annotated[int, typer.Argument(help="Run id (see `bfc-results runs`).")],
    db: DbOption = Path("results.db"),
    every: Annotated[
        int, typer.Option(min=1, help="Only every N-th generation (and the last).")
    ] = 1,
    last: Annotated[int | None, typer.Option(min=1, help="Only the last N generations.")] = None,
    as_json: JsonOption = False,
    as_csv: Annotated[bool, typer.Option("--csv", help="Print CSV instead of a table.")] = False,
) -> None:
    """Print one run's rows, one per generation.

    Every column (--every, --last to thin them), as stored: '-' for NULL (and NaN, which
    SQLite stores as NULL), inf for infinities; --json writes both as null."""
    from bfc.coordinator.results.generations import print_rows, select_rows

    if as_json and as_csv:
        raise typer.BadParameter("--json and --csv exclude each other; choose one",
                                 param_hint="--json / --csv")
    database = _open(db)
    rows = database.generation_rows(run_id)
    if not rows:  # a run that is not there is bad input, as a database that is not there
        known = any(row["run_id"] == run_id for row in database.run_summaries())
        fail(f"run {run_id} has no generations in {db}" if known else
             f"there is no run {run_id} in {db} (see `bfc-results runs`)")
    rows = select_rows(rows, every, last)
    print_rows(rows, run_id, "json" if as_json else "csv" if as_csv else "table", _console())


@app.command(epilog=examples("bfc-results table --db results.db",
                             "bfc-results table --markdown --where sensing=corrected"))
def table(
    db: DbOption = Path("results.db"),
    as_json: JsonOption = False,
    markdown: Annotated[bool, typer.Option("--markdown", help="Print GitHub Markdown.")] = False,
    sensing: Annotated[str | None, typer.Option(help="Only this sensing mode.")] = None,
    include_unfinished: Annotated[
        bool, typer.Option(help="Count runs that are not completed too.")
    ] = False,
    where: WhereOption = None,
    sequences: SequencesOption = False,
    baseline: DecideBaselineOption = None,
    alpha: AlphaOption = None,
    min_effect: MinEffectOption = None,
    effect_size: EffectSizeOption = None,
    rounds: RoundsOption = None,
) -> None:
    """Print the converged scores as the paper's Table 1 does.

    Converged score (mean ± 95 % t interval over distinct seeds), and, for runs of the
    paper's configuration, the paper's score and overlap (both ± 1.96 SE).
    NULL, NaN and +-inf scores and evaluations are left out of every mean (n/a: none left).
    A study that decided its seeds ([decide]) shows its decisions below the table;
    --sequences shows them alone (--json: their data) for any runs (docs/method.md §9)."""
    from bfc.coordinator.results import table as results_table

    _one_format(as_json, markdown)
    filters = where_filters(where)
    database = _open(db)
    if sequences or any(value is not None for value in (baseline, alpha, min_effect,
                                                        effect_size, rounds)):
        from bfc.coordinator.results.study_cli import show_sequences

        show_sequences(database, filters, (baseline, alpha, min_effect, effect_size, rounds),
                       "json" if as_json else "markdown" if markdown else "terminal",
                       _console())
        return
    rows = results_table.table_rows(database, sensing, include_unfinished, filters)
    _note(results_table.left_out_note(rows))
    if as_json:
        typer.echo(json_text(rows))
        return
    if markdown:
        typer.echo(results_table.markdown(rows), nl=False)
        return
    if not rows:
        selection = " matching --where" if filters else ""
        typer.echo(f"no completed runs{selection} in {db} (try --include-unfinished)",
                   err=True)
        raise typer.Exit(1)
    from bfc.coordinator.results.table_terminal import print_table

    print_table(rows, str(db), _console())
    from bfc.coordinator.results.study_cli import show_stored_study

    show_stored_study(database, filters, _console())


def _baseline_filters(items: list[str] | None) -> dict:
    """The --baseline-where settings, or a usage error (exit 2) naming the nearest key."""
    from bfc.coordinator.results.grouping import parse_where

    try:
        return parse_where(items, "--baseline-where")
    except ValueError as error:
        raise typer.BadParameter(str(error), param_hint="--baseline-where") from None


@app.command(epilog=examples(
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


@app.command(epilog=examples("bfc-results curves --out curves.png --paper"))
def curves(
    out: Annotated[Path, typer.Option(help="Figure to write: .png, .pdf or .svg.")
                   ] = Path("curves.png"),
    db: DbOption = Path("results.db"),
    window: Annotated[int, typer.Option(min=1, help="Moving-average window (generations).")] = 100,
    title: Annotated[str | None, typer.Option(help="Figure title.")] = None,
    variant: Annotated[
        list[str] | None,
        typer.Option(metavar="NAME",
                     help="Only these variants (names or comma-separated lists; repeatable)."),
    ] = None,
    paper: Annotated[
        bool, typer.Option(help="Mark the paper's converged scores at the final generation.")
    ] = False,
    where: WhereOption = None,
) -> None:
    """Draw the learning curves of the completed runs.

    Mean over runs, smoothed, with a 95 % t band; NULL, NaN and +-inf scores are left out of
    the averages (a gap where none is left)."""
    from bfc.coordinator.results.curves import figure_format, plot_curves

    try:
        figure_format(out)
    except ValueError as error:
        raise typer.BadParameter(str(error), param_hint="--out") from None
    check_out(out)
    filters = where_filters(where)
    chosen = chosen_variants(variant)
    database = _open(db)
    labels = plot_curves(database, out, window, title, chosen, paper, filters)
    if not labels:
        selection = (" of those variants" if chosen else "") + (
            " matching --where" if filters else "")
        typer.echo(f"no completed runs{selection} in {db}; "
                   f"nothing to plot, {out} not written", err=True)
        raise typer.Exit(1)
    typer.echo(f"wrote {out} ({len(labels)} curves)")


@app.command(epilog=examples("bfc-results diff 1 2 --db results.db",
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


# report, serve, replay and rebuild-db live in cli_report.py
from bfc.coordinator.results import cli_report  # noqa: E402

cli_report.register(app)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
