"""The options and small helpers that the ``bfc-results`` command modules share (cli.py,
cli_compare.py): the database, ``--where`` and ``--json`` options, one output format, the
read-only opening of a database and the console."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from bfc.coordinator.results.opening import open_reader
from bfc.coordinator.store.reads import ResultsReader

DbOption = Annotated[Path, typer.Option(help="Results database (SQLite).")]
WhereOption = Annotated[
    list[str] | None,
    typer.Option("--where", metavar="KEY=VALUE",
                 help="Only runs with this setting, e.g. domain.coupling=3 or "
                      "sensing=corrected (repeatable; all must hold)."),
]
JsonOption = Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")]
MarkdownOption = Annotated[bool, typer.Option("--markdown", help="Print GitHub Markdown.")]


def one_format(as_json: bool, markdown: bool) -> None:
    if as_json and markdown:
        raise typer.BadParameter("--json and --markdown exclude each other; choose one",
                                 param_hint="--json / --markdown")


def open_database(db: Path) -> ResultsReader:
    """The database, read-only; a clear error and exit 2 if it cannot be read."""
    return open_reader(db)


def console() -> Console:
    """A terminal's own width; wide enough for whole rows when piped."""
    found = Console()
    return found if found.is_terminal else Console(width=200)
