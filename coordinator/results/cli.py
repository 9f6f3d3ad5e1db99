"""``bfc-results``: query what was run (DESIGN 5). Read-only."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from bfc.common.errors import BfcError
from bfc.coordinator.store.queries import ResultsReader, open_read_only

app = typer.Typer(
    help="Query the results database of bfc.", no_args_is_help=True, add_completion=False
)

DbOption = Annotated[Path, typer.Option(help="Results database (SQLite).")]
JsonOption = Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")]


def _open(db: Path) -> ResultsReader:
    """The database, read-only; a clear error and exit 2 if it cannot be read."""
    try:
        return open_read_only(db)
    except BfcError as error:
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(2) from None


def _console() -> Console:
    """A terminal's own width; wide enough for whole rows when piped."""
    console = Console()
    return console if console.is_terminal else Console(width=200)


@app.command()
def runs(db: DbOption = Path("results.db"), as_json: JsonOption = False) -> None:
    """List the runs: variant, seed, status, generations done, converged score."""
    database = _open(db)
    rows = database.run_summaries()
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
        return
    table = Table(title=f"runs in {db}")
    for column in ("run", "variant", "seed", "sensing", "status", "generations", "converged"):
        table.add_column(column, justify="right" if column in ("run", "seed") else "left")
    for row in rows:
        score = row["converged_score"]
        table.add_row(
            str(row["run_id"]),
            row["variant"],
            str(row["seed"]),
            row["sensing"],
            row["status"],
            f"{row['generations']}/{row['generations_planned']}",
            "-" if score is None else f"{score:.3f}",
        )
    _console().print(table)


@app.command()
def generations(
    run_id: Annotated[int, typer.Argument(help="Run id (see `bfc-results runs`).")],
    db: DbOption = Path("results.db"),
    as_json: JsonOption = False,
) -> None:
    """Per-generation rows of one run."""
    database = _open(db)
    rows = database.generation_rows(run_id)
    if not rows:
        typer.echo(f"error: run {run_id} has no generations in {db}", err=True)
        raise typer.Exit(1)
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
        return
    table = Table(title=f"run {run_id}")
    columns = [
        "generation",
        "score",
        "trace_lambda",
        "mean_return",
        "best_return",
        "critic_f",
        "critic_error",
    ]
    for column in columns:
        table.add_column(column, justify="right")
    for row in rows:
        table.add_row(*("-" if row[c] is None else f"{row[c]:.4g}" for c in columns))
    _console().print(table)


@app.command()
def table(
    db: DbOption = Path("results.db"),
    as_json: JsonOption = False,
    markdown: Annotated[bool, typer.Option("--markdown", help="Print GitHub Markdown.")] = False,
    sensing: Annotated[str | None, typer.Option(help="Only this sensing mode.")] = None,
    include_unfinished: Annotated[
        bool, typer.Option(help="Count runs that are not completed too.")
    ] = False,
) -> None:
    """The paper's Table 1: converged score (mean +- 1.96 SE over runs) beside the paper's."""
    from bfc.coordinator.results import table as results_table

    database = _open(db)
    rows = results_table.table_rows(database, sensing, include_unfinished)
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
        return
    if markdown:
        typer.echo(results_table.markdown(rows), nl=False)
        return
    if not rows:
        typer.echo(f"no completed runs in {db} (try --include-unfinished)", err=True)
        raise typer.Exit(1)
    view = Table(title=f"converged scores in {db} (mean over runs ± 1.96 SE)")
    for column in (
        "variant",
        "paper row",
        "sensing",
        "runs",
        "converged",
        "evaluation",
        "paper",
        "overlap",
    ):
        view.add_column(column, justify="right" if column == "runs" else "left")
    for row in rows:
        view.add_row(
            row["variant"],
            row["paper_row"] or "-",
            row["sensing"],
            str(row["runs"]),
            results_table.format_interval(row["converged_mean"], row["converged_ci95"]),
            results_table.format_interval(row["evaluation_mean"], row["evaluation_ci95"]),
            results_table.format_interval(row["paper_mean"], row["paper_ci95"]),
            {True: "yes", False: "no", None: "-"}[row["agrees_with_paper"]],
        )
    _console().print(view)


@app.command()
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
) -> None:
    """Paired differences of converged scores, seed by seed: one variant against another, or
    every variant against the same variant in --baseline-db (mean ± 1.96 SE of the pairs)."""
    from bfc.coordinator.results import compare as results_compare

    if baseline_db is None and baseline_variant is None:
        raise typer.BadParameter(
            "give --baseline-db (the same variants in another database) or --baseline-variant",
            param_hint="--baseline-db",
        )
    if baseline_variant is not None and variant is None:
        raise typer.BadParameter("--baseline-variant needs --variant", param_hint="--variant")
    database = _open(db)
    baseline = _open(baseline_db) if baseline_db is not None else None
    try:
        rows = results_compare.compare_rows(
            database, baseline, variant, baseline_variant, include_unfinished
        )
    except BfcError as error:
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(2) from None
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
        return
    if not rows:
        typer.echo("no runs to pair: no seed is on both sides (try --include-unfinished)",
                   err=True)
        raise typer.Exit(1)
    if markdown:
        typer.echo(results_compare.markdown(rows), nl=False)
        return
    view = Table(title="converged score, first minus baseline, paired by seed (± 1.96 SE)")
    for column in ("variant", "baseline", "pairs", "mean", "baseline mean", "difference",
                   "higher / lower"):
        view.add_column(column, justify="left" if column in ("variant", "baseline") else "right")
    for row in rows:
        view.add_row(
            f"{row['variant']} ({', '.join(row['sensing'])})",
            f"{row['baseline_variant']} ({', '.join(row['baseline_sensing'])})",
            str(row["pairs"]),
            f"{row['mean']:.2f}",
            f"{row['baseline_mean']:.2f}",
            results_compare.format_interval(row["difference_mean"], row["difference_ci95"]),
            f"{row['higher']} / {row['lower']}",
        )
    _console().print(view)


@app.command()
def curves(
    out: Annotated[Path, typer.Option(help="PNG file to write.")],
    db: DbOption = Path("results.db"),
    window: Annotated[int, typer.Option(min=1, help="Moving-average window (generations).")] = 100,
    title: Annotated[str | None, typer.Option(help="Figure title.")] = None,
) -> None:
    """Learning curves of the completed runs as a PNG: mean over runs, smoothed, 95 % band."""
    from bfc.coordinator.results.curves import plot_curves

    database = _open(db)
    labels = plot_curves(database, out, window, title)
    if not labels:
        typer.echo(f"no completed runs in {db}; nothing to plot", err=True)
        raise typer.Exit(1)
    typer.echo(f"wrote {out} ({len(labels)} curves)")


# report, serve, replay and rebuild-db live in cli_report.py
from bfc.coordinator.results import cli_report  # noqa: E402

cli_report.register(app)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
