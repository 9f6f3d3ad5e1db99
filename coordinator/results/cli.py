"""``bfc-results``: query what was run (docs/design.md §5.3). Read-only."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from bfc.common.version import examples, version_option
from bfc.coordinator.results.cli_options import (
    DbOption,
    JsonOption,
    WhereOption,
    console,
    one_format,
    open_database,
)
from bfc.coordinator.results.opening import (
    ReadingCommands,
    check_out,
    chosen_variants,
    fail,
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

app = typer.Typer(help="Query the results database of bfc.", no_args_is_help=True,
                  cls=ReadingCommands, rich_markup_mode=None)
VersionOption = version_option("bfc-results")


@app.callback()
def _main(version: VersionOption = False) -> None:
    """Query the results database of bfc."""


_one_format, _open, _console = one_format, open_database, console


def _note(text: str | None) -> None:
    if text:
        typer.echo(text, err=True)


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


# report, serve, replay and rebuild-db live in cli_report.py; compare and diff in
# cli_compare.py
from bfc.coordinator.results import cli_compare, cli_report  # noqa: E402

cli_compare.register(app)

cli_report.register(app)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
