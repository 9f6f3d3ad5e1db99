"""The one reader of a results database, and how ``bfc-results`` opens a file for it.

:class:`Reads` is every read of the tables (the queue of runs, runs and events, scores,
replays); ResultsStore, the writer, reads through it. :func:`open_read_only` opens a file
read-only (SQLite's ``mode=ro``) for a :class:`ResultsReader`: a reader never creates,
migrates or locks a file for writing, so ``bfc-results`` on a 0-byte or foreign file changes
nothing, and a running coordinator is never slowed by a writer lock. The results package only
formats what these return. A damaged page met by any query is a StorageError of one line
(store/health.py) in the ``bfc-results`` commands.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path

import sqlite_utils

from bfc.common.errors import StorageError
from bfc.coordinator.store import health
from bfc.coordinator.store.reads.replays import Replays
from bfc.coordinator.store.reads.run_queue import RunQueue
from bfc.coordinator.store.reads.runs_and_events import RunsAndEvents
from bfc.coordinator.store.reads.scores import Scores
from bfc.coordinator.store.reads.studies import Studies

#: tables a bfc database has; a file without them is not one
_REQUIRED = {"runs", "generations", "evaluations"}


class Reads(RunQueue, RunsAndEvents, Scores, Replays, Studies):
    """Every read of ``self.db`` (a sqlite_utils Database); nothing here writes."""


def open_read_only(path: str | Path) -> ResultsReader:
    """A reader of the bfc database at ``path``; StorageError if it is missing, not SQLite,
    or not a bfc database. Nothing is written to the file."""
    path = Path(path)
    if not path.exists():
        raise StorageError(f"{path} does not exist")
    try:
        connection = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True)
    except sqlite3.Error as error:  # unreadable (permissions, a directory)
        raise health.storage_error(error, path) from None
    try:
        tables = {row[0] for row in connection.execute(
            "select name from sqlite_master where type = 'table'")}
    except sqlite3.DatabaseError as error:
        connection.close()
        raise health.storage_error(error, path) from None
    if not _REQUIRED <= tables:
        connection.close()
        raise StorageError(f"{path} is not a bfc results database (no runs table)")
    return ResultsReader(sqlite_utils.Database(connection), path)


class ResultsReader(Reads):
    """The reads over one results database opened read-only (:func:`open_read_only`)."""

    def __init__(self, db: sqlite_utils.Database, path: Path) -> None:
        self.db = db
        self.path = path

    def close(self) -> None:
        self.db.close()
