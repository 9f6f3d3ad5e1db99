"""Reading a results database: every query of ``bfc-results`` and the progress summary.

:func:`open_read_only` opens the file read-only (SQLite's ``mode=ro``): a reader never creates,
migrates or locks a file for writing, so ``bfc-results`` on a 0-byte or foreign file changes
nothing, and a running coordinator is never slowed by a writer lock. :class:`ResultsReader`
holds the SQL; the results package only formats what it returns.

Stored values a run should never have (NULL, NaN, which SQLite stores as NULL, +-inf, text in a
numeric column) read as missing wherever a mean is taken (:func:`finite`): a converged score,
an evaluation, a curve's point leave them out. A damaged page met by any query is a
StorageError of one line (store/health.py) in the ``bfc-results`` commands.
"""

from __future__ import annotations

import json
import math
import sqlite3
from pathlib import Path
from typing import Any

import numpy as np
import sqlite_utils

from bfc.common.constants import CONVERGED_WINDOW
from bfc.common.errors import StorageError
from bfc.coordinator.store import health

#: the largest finite double; SQLite has no isfinite(), and stores NaN as NULL
_LARGEST = "1.7976931348623157e308"


def finite(column: str) -> str:
    """SQL: ``column`` if it holds a finite number, else NULL (for NULL, +-inf, and text or
    blobs in a numeric column). SQLite's aggregates skip NULLs, so means leave them out."""
    return (f"(case when typeof({column}) in ('integer', 'real') "
            f"and abs({column}) <= {_LARGEST} then {column} end)")


_RUN_SUMMARY_SQL = f"""
select
  runs.id as run_id, runs.experiment_id, runs.variant, runs.seed, runs.sensing, runs.status,
  runs.generations as generations_planned,
  (select count(*) from generations g where g.run_id = runs.id) as generations,
  (select avg(score) from (
      select {finite("score")} as score from generations g where g.run_id = runs.id
      order by g.generation desc limit {CONVERGED_WINDOW})) as converged_score,
  (select count(*) - count(score) from (
      select {finite("score")} as score from generations g where g.run_id = runs.id
      order by g.generation desc limit {CONVERGED_WINDOW})) as converged_left_out,
  runs.created_at, runs.updated_at, runs.finished_at
from runs
order by runs.id
"""

#: a generation number that can index a curve (not NULL, text or negative)
_GENERATION_OK = "typeof(generation) = 'integer' and generation >= 0"

#: tables a bfc database has; a file without them is not one
_REQUIRED = {"runs", "generations", "evaluations"}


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


class ResultsReader:
    """Read-only queries over one results database."""

    def __init__(self, db: sqlite_utils.Database, path: Path) -> None:
        self.db = db
        self.path = path

    def close(self) -> None:
        self.db.close()

    def run_summaries(self) -> list[dict[str, Any]]:
        """One dict per run: ids, variant, seed, status, generations done and converged score
        (the mean logged score over the last 250 generations, or over those that exist)."""
        return run_summaries(self.db)

    def experiment_provenance(self) -> dict[str, dict[str, Any]]:
        """experiment id -> its code version, host, command and environment (the versions of
        Python and the key packages, and the machine; None for databases from before
        schema 2)."""
        columns = {column.name for column in self.db["experiments"].columns}
        environment = "environment" if "environment" in columns else "null as environment"
        found = {}
        for row in self.db.query(
                f"select id, code_version, host, command, {environment} from experiments"):
            found[row["id"]] = {
                "code_version": row["code_version"],
                "host": row["host"],
                "command": row["command"],
                "environment": json.loads(row["environment"]) if row["environment"] else None,
            }
        return found

    def generation_rows(self, run_id: int) -> list[dict[str, Any]]:
        """Every column of the run's generations rows, in generation order; a numeric column
        holding text or a blob reads as None (+-inf stay, as stored)."""
        columns = [f"case when typeof({column.name}) in ('integer', 'real', 'null') then "
                   f"{column.name} end as {column.name}"
                   if column.type.upper() in ("INTEGER", "FLOAT", "REAL") else column.name
                   for column in self.db["generations"].columns]
        return [dict(row) for row in self.db.query(
            f"select {', '.join(columns)} from generations where run_id = ? "
            "order by generation", [run_id])]

    def evaluation_means(self) -> dict[int, float | None]:
        """run id -> mean return of its final evaluation; None where it is not a finite
        number (NULL, NaN, +-inf), so that no mean counts it."""
        return {row["run_id"]: row["mean_return"] for row in self.db.query(
            f"select run_id, {finite('mean_return')} as mean_return from evaluations")}

    def run_configs(self) -> dict[int, str]:
        """run id -> its stored config (JSON text)."""
        return {row["id"]: row["config"] for row in self.db.query("select id, config from runs")}

    def completed_groups(self) -> list[tuple[str, str]]:
        """The distinct (variant, sensing) pairs of completed runs."""
        return [(row["variant"], row["sensing"]) for row in self.db.query(
            "select distinct variant, sensing from runs where status = 'completed'")]

    def score_matrix(self, variant: str, sensing: str) -> np.ndarray:
        """float64[runs, generations] of the logged scores of the completed runs of
        (variant, sensing), NaN where missing."""
        runs = [row["id"] for row in self.db.query(
            "select id from runs where variant = ? and sensing = ? and status = 'completed' "
            "order by id", [variant, sensing])]
        return self.runs_score_matrix(runs)

    def runs_score_matrix(self, runs: list[int]) -> np.ndarray:
        """float64[runs, generations] of the logged scores of the given runs, in that order,
        NaN where missing."""
        if not runs:
            return np.zeros((0, 0))
        marks = ",".join("?" * len(runs))
        length = next(self.db.query(
            f"select max(generation) + 1 as n from generations where run_id in ({marks}) "
            f"and {_GENERATION_OK}", runs))["n"] or 0
        matrix = np.full((len(runs), length), np.nan)
        for index, run_id in enumerate(runs):
            for row in self.db.query(
                    f"select generation, {finite('score')} as score from generations "
                    f"where run_id = ? and {_GENERATION_OK}", [run_id]):
                if row["score"] is not None:
                    matrix[index, row["generation"]] = row["score"]
        return matrix


#: generations in the progress display's smoothed score
RECENT_WINDOW = 100


def recent_mean_score(db: sqlite_utils.Database, run_ids: list[int],
                      window: int = RECENT_WINDOW) -> float | None:
    """The mean over the given runs of each run's mean logged score over its last ``window``
    generations (fewer if it has fewer); None before any row."""
    means = []
    for run_id in run_ids:
        row = next(db.query(
            f"select avg(score) as mean from (select {finite('score')} as score from "
            "generations where run_id = ? order by generation desc limit ?)", [run_id, window]))
        if row["mean"] is not None and math.isfinite(row["mean"]):
            means.append(row["mean"])
    return sum(means) / len(means) if means else None


def run_summaries(db: sqlite_utils.Database) -> list[dict[str, Any]]:
    """:meth:`ResultsReader.run_summaries` on an open database (the writer's, in the CLI).
    ``converged_score`` is the mean of the finite scores of the run's last 250 generations
    rows (None if it has none, or their mean overflows); ``converged_left_out`` counts the
    rows of that window left out (NULL, NaN, +-inf)."""
    rows = [dict(row) for row in db.query(_RUN_SUMMARY_SQL)]
    for row in rows:
        score = row["converged_score"]
        if score is not None and not math.isfinite(score):
            row["converged_score"] = None
    return rows
