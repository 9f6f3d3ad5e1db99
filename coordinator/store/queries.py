"""Reading a results database: every query of ``bfc-results`` and the progress summary.

:func:`open_read_only` opens the file read-only (SQLite's ``mode=ro``): a reader never creates,
migrates or locks a file for writing, so ``bfc-results`` on a 0-byte or foreign file changes
nothing, and a running coordinator is never slowed by a writer lock. :class:`ResultsReader`
holds the SQL; the results package only formats what it returns.
"""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path
from typing import Any

import numpy as np
import sqlite_utils

from bfc.common.constants import CONVERGED_WINDOW
from bfc.common.errors import StorageError

_RUN_SUMMARY_SQL = f"""
select
  runs.id as run_id, runs.experiment_id, runs.variant, runs.seed, runs.sensing, runs.status,
  runs.generations as generations_planned,
  (select count(*) from generations g where g.run_id = runs.id) as generations,
  (select avg(score) from (
      select score from generations g where g.run_id = runs.id
      order by g.generation desc limit {CONVERGED_WINDOW})) as converged_score,
  runs.created_at, runs.updated_at, runs.finished_at
from runs
order by runs.id
"""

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
        tables = {row[0] for row in connection.execute(
            "select name from sqlite_master where type = 'table'")}
    except sqlite3.DatabaseError as error:
        raise StorageError(f"{path} is not an SQLite database ({error})") from None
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
        """Every column of the run's generations rows, in generation order."""
        return [dict(row) for row in self.db.query(
            "select * from generations where run_id = ? order by generation", [run_id])]

    def evaluation_means(self) -> dict[int, float]:
        """run id -> mean return of its final evaluation."""
        return {row["run_id"]: row["mean_return"]
                for row in self.db.query("select run_id, mean_return from evaluations")}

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
            f"select max(generation) + 1 as n from generations where run_id in ({marks})",
            runs))["n"] or 0
        matrix = np.full((len(runs), length), np.nan)
        for index, run_id in enumerate(runs):
            for row in self.db.query(
                    "select generation, score from generations where run_id = ?", [run_id]):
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
            "select avg(score) as mean from (select score from generations where run_id = ? "
            "order by generation desc limit ?)", [run_id, window]))
        if row["mean"] is not None:
            means.append(row["mean"])
    return sum(means) / len(means) if means else None


def run_summaries(db: sqlite_utils.Database) -> list[dict[str, Any]]:
    """:meth:`ResultsReader.run_summaries` on an open database (the writer's, in the CLI)."""
    return [dict(row) for row in db.query(_RUN_SUMMARY_SQL)]
