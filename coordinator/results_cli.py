"""``bfc-results``: query what was run (DESIGN 5). Read-only."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from common.errors import BfcError
from coordinator.results_queries import run_summaries

app = typer.Typer(
    help="Query the results database of bfc.", no_args_is_help=True, add_completion=False
)

DbOption = Annotated[Path, typer.Option(help="Results database (SQLite).")]
JsonOption = Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")]


def _open(db: Path):
    from coordinator.storage import open_database

    if not db.exists():
        typer.echo(f"error: {db} does not exist", err=True)
        raise typer.Exit(2)
    try:
        return open_database(db)
    except BfcError as error:
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(2) from None


@app.command()
def runs(db: DbOption = Path("results.db"), as_json: JsonOption = False) -> None:
    """List the runs: variant, seed, status, generations done, converged score."""
    database = _open(db)
    rows = run_summaries(database)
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
    Console().print(table)


@app.command()
def generations(
    run_id: Annotated[int, typer.Argument(help="Run id (see `bfc-results runs`).")],
    db: DbOption = Path("results.db"),
    as_json: JsonOption = False,
) -> None:
    """Per-generation rows of one run."""
    database = _open(db)
    rows = [
        dict(r)
        for r in database.query(
            "select * from generations where run_id = ? order by generation", [run_id]
        )
    ]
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
    Console().print(table)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
