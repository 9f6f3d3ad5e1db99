"""How the ``bfc-results`` commands open their databases, and what they say when one cannot be
read: one ``error:`` line and exit code 2, never a traceback.

:func:`open_reader` opens a database read-only (store/reads/) and remembers it for the
command being run (one at a time in a process). :class:`ReadingCommands`, the group of every
``bfc-results`` command, turns an SQLite error raised anywhere in a command (a damaged page
that a query met halfway) into that line: it asks SQLite's quick_check which of the command's
databases is damaged (``compare`` may read two) and names it with how to recover it
(store/health.py).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from bfc.common.cli_errors import EXIT_BAD_INPUT, OneLineGroup
from bfc.common.errors import BfcError
from bfc.coordinator.store import health
from bfc.coordinator.store.reads import ResultsReader, open_read_only

EXIT_ERROR = EXIT_BAD_INPUT
#: the databases the command being run has opened, in order: path, whether its -wal and -shm
#: files were there before, and the reader
_opened: list[tuple[Path, tuple[bool, bool], ResultsReader | None]] = []


def fail(message: str) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(EXIT_ERROR)


def check_out(out: Path) -> None:
    """Refuse an ``--out`` that cannot be written, before any work: one error line, exit 2.

    A folder that does not exist is not created: a typo in its name would scatter the output
    into a new folder unnoticed; the line says how to create it."""
    folder = out.parent
    if out.is_dir():
        fail(f"--out {out} is a folder; give a file name in it")
    if not folder.is_dir():
        what = "is not a folder" if folder.exists() else "does not exist"
        fail(f"--out {out}: the folder {folder} {what}; create it first "
             f"(mkdir -p {folder}) or choose another --out")


def where_filters(items: list[str] | None) -> dict[str, Any]:
    """The --where filters, or a usage error (exit 2) naming the nearest valid key."""
    from bfc.coordinator.results.grouping import parse_where

    try:
        return parse_where(items)
    except ValueError as error:
        raise typer.BadParameter(str(error), param_hint="--where") from None


def chosen_variants(items: list[str] | None) -> list[str] | None:
    """The --variant names (None: every variant), or a usage error (exit 2)."""
    if not items:
        return None
    from bfc.coordinator.critics.variant_lists import VariantListError, parse_variants

    try:
        return parse_variants(items)
    except VariantListError as error:
        raise typer.BadParameter(str(error), param_hint="--variant") from None


def open_reader(db: Path) -> ResultsReader:
    """The database, read-only; one error line and exit 2 if it cannot be read."""
    existed = health.files_beside(db)
    try:
        reader = open_read_only(db)
    except BfcError as error:
        health.remove_created(db, existed)
        fail(str(error))
        raise  # (fail raised)
    _opened.append((db, existed, reader))
    return reader


def _close_all() -> None:
    """Close the command's readers; remove the -wal and -shm files that they created."""
    for path, existed, reader in _opened:
        if reader is not None:
            reader.close()
        health.remove_created(path, existed)


def explain(error: BaseException, opened: list[Path]) -> str | None:
    """The line for an SQLite error met while reading ``opened`` (None: not SQLite's)."""
    problem = health.storage_error(error, opened[0] if opened else Path("the database"))
    if problem is None:
        return None
    for path in opened:  # which one is damaged, in quick_check's words
        try:
            health.check_file(path)
        except BfcError as found:
            return str(found)
    if len(opened) > 1:  # SQLite's check passes them all: name them all
        return f"cannot read {' or '.join(map(str, opened))}: {error}"
    return str(problem)


class ReadingCommands(OneLineGroup):
    """The commands' group: an SQLite error in any command becomes one line, exit 2 (and a
    usage error one line too, common/cli_errors.py)."""

    def invoke(self, ctx: typer.Context):
        _opened.clear()
        try:
            return super().invoke(ctx)
        except Exception as error:
            line = explain(error, [path for path, _, _ in _opened])
            if line is None:
                raise
            _close_all()
            typer.echo(f"error: {line}", err=True)
            raise typer.Exit(EXIT_ERROR) from None
