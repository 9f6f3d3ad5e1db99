"""Is a results database file sound? SQLite's ``PRAGMA quick_check`` before a coordinator
writes to it, and one plain line for any SQLite error a reader meets (docs/design.md §4.5).

``bfc-coordinator start`` (on an existing file) and ``resume`` call :func:`check_file` first:
a damaged file is refused before anything is opened for writing, with how to get its data
back, so no run is computed into it. A reader (``bfc-results``) does not scan the whole file
on every command; it turns the SQLite error of a damaged page it meets into the same line
(:func:`storage_error`).

The check opens the file read-only (``mode=ro``). On a WAL database SQLite then creates the
empty ``-wal`` and ``-shm`` files beside it if they are missing; when the file is refused they
are removed again, so a refused file is left exactly as it was found.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path

from bfc.common.errors import StorageError

#: how many of quick_check's findings the message quotes
QUOTED_PROBLEMS = 2
#: files above this size get a line saying that they are being checked (it reads every page)
ANNOUNCED_BYTES = 2**30


class DatabaseDamagedError(StorageError):
    """SQLite finds the file damaged (quick_check, or a page it could not read)."""


def recovery_hint(path: Path) -> str:
    return (f"recover what it holds with `sqlite3 {path} .recover > recovered.sql` (then "
            f"`sqlite3 new.db < recovered.sql`), or use a backup")


def damaged(path: Path, problem: str) -> DatabaseDamagedError:
    """The one-line error of a damaged file: what SQLite found, and how to recover."""
    return DatabaseDamagedError(f"{path} is damaged (SQLite: {problem}); {recovery_hint(path)}")


def not_sqlite(path: Path, error: sqlite3.DatabaseError) -> StorageError:
    return StorageError(f"{path} is not an SQLite database ({error}); refusing to touch it")


def _one_line(findings: list[str]) -> str:
    """quick_check's findings, without its ``*** in database main ***`` headers, joined."""
    lines = [line.strip() for finding in findings for line in finding.splitlines()]
    lines = [line for line in lines if line and not line.startswith("***")]
    quoted = "; ".join(lines[:QUOTED_PROBLEMS])
    more = len(lines) - QUOTED_PROBLEMS
    return quoted + (f"; and {more} more" if more > 0 else "")


def quick_check(connection: sqlite3.Connection) -> str | None:
    """What ``PRAGMA quick_check`` finds wrong, in one line; None when it says ``ok``.
    Raises sqlite3.DatabaseError when SQLite cannot even start the check."""
    findings = [row[0] for row in connection.execute(
        f"PRAGMA quick_check({QUOTED_PROBLEMS + 1})")]
    if findings == ["ok"]:
        return None
    return _one_line([str(finding) for finding in findings])


def check_file(path: str | Path) -> None:
    """StorageError (DatabaseDamagedError for a damaged file) unless ``path`` is a sound
    SQLite file; nothing is written to it. A missing or empty file passes: it is new."""
    path = Path(path)
    if not path.is_file() or path.stat().st_size == 0:
        return
    existed = files_beside(path)
    problem: StorageError | None = None
    connection = None
    try:
        connection = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True)
        found = quick_check(connection)
        if found is not None:
            problem = damaged(path, found)
    except sqlite3.DatabaseError as error:
        problem = storage_error(error, path)
    finally:
        if connection is not None:
            connection.close()
    if problem is not None:
        remove_created(path, existed)
        raise problem


def files_beside(path: Path) -> tuple[bool, bool]:
    """Whether the ``-wal`` and ``-shm`` files of ``path`` exist (before opening it)."""
    return Path(f"{path}-wal").exists(), Path(f"{path}-shm").exists()


def remove_created(path: Path, existed: tuple[bool, bool]) -> None:
    """Remove the ``-wal`` and ``-shm`` files that opening ``path`` read-only created (not
    there before, ``existed``), once closed, while the ``-wal`` is empty: no writer used it."""
    wal, shm = Path(f"{path}-wal"), Path(f"{path}-shm")
    if existed[0] or (wal.exists() and wal.stat().st_size > 0):
        return  # not ours, or a writer's: leave them
    wal.unlink(missing_ok=True)
    if not existed[1]:
        shm.unlink(missing_ok=True)


def storage_error(error: BaseException, path: str | Path) -> StorageError | None:
    """The one-line StorageError for an SQLite error met while using the file at ``path``
    (None if ``error`` is not SQLite's): damaged, not SQLite, or another failure to read."""
    if not isinstance(error, sqlite3.Error):
        return None
    path = Path(path)
    name = getattr(error, "sqlite_errorname", "") or ""
    text = str(error)
    if name == "SQLITE_NOTADB" or "file is not a database" in text:
        return not_sqlite(path, error)
    if name.startswith("SQLITE_CORRUPT") or "malformed" in text:
        return damaged(path, text)
    return StorageError(f"cannot read {path}: {text}")
