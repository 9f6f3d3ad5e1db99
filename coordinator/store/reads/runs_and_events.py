"""Reads of the runs, experiments and events tables: summaries, progress, provenance.

The module functions work on any open database (the writer's too: the progress display and
the live score read through them); :class:`RunsAndEvents` offers them, and the other reads of
these tables, as methods of the reader.
"""

from __future__ import annotations

import json
import math
from typing import Any

import sqlite_utils

from bfc.common.constants import CONVERGED_WINDOW
from bfc.coordinator.store.reads.sql import finite, table_names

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

#: generations in the progress display's smoothed score
RECENT_WINDOW = 100


def run_summaries(db: sqlite_utils.Database) -> list[dict[str, Any]]:
    """One dict per run: ids, variant, seed, status, generations done and converged score.
    ``converged_score`` is the mean of the finite scores of the run's last 250 generations
    rows (None if it has none, or their mean overflows); ``converged_left_out`` counts the
    rows of that window left out (NULL, NaN, +-inf)."""
    rows = [dict(row) for row in db.query(_RUN_SUMMARY_SQL)]
    for row in rows:
        score = row["converged_score"]
        if score is not None and not math.isfinite(score):
            row["converged_score"] = None
    return rows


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


class RunsAndEvents:
    """Reads of ``self.db``'s runs, experiments and events."""

    db: Any

    def run_summaries(self) -> list[dict[str, Any]]:
        """:func:`run_summaries` of this database."""
        return run_summaries(self.db)

    def run_row(self, run_id: int) -> dict[str, Any] | None:
        """The run's row of ``runs`` (config as JSON text), or None."""
        rows = list(self.db.query("select * from runs where id = ?", [run_id]))
        return dict(rows[0]) if rows else None

    def run_configs(self) -> dict[int, str]:
        """run id -> its stored config (JSON text)."""
        return {row["id"]: row["config"] for row in self.db.query("select id, config from runs")}

    def progress(self) -> list[dict[str, Any]]:
        """Per run: id, variant, seed, sensing, status, generations done and planned,
        updated_at (cheap: no scan of ``generations``; for the live page's frequent polls)."""
        return [dict(row) for row in self.db.query(
            "select id as run_id, variant, seed, sensing, status, generations_done, "
            "generations, updated_at from runs order by id")]

    def data_version(self) -> tuple:
        """Changes whenever the coordinator commits: the runs' progress, cheaply."""
        row = self.db.execute(
            "select count(*), coalesce(sum(generations_done), 0), max(updated_at) from runs"
        ).fetchone()
        return tuple(row)

    def experiments(self) -> list[dict[str, Any]]:
        """Every experiment: id, created_at, command, code_version, host."""
        if "experiments" not in table_names(self.db):
            return []
        return [dict(row) for row in self.db.query(
            "select * from experiments order by created_at")]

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

    def events(self, limit: int = 200) -> list[dict[str, Any]]:
        """The latest events (worker joins and losses, re-queues, failures), newest first."""
        if "events" not in table_names(self.db):
            return []
        return [dict(row) for row in self.db.query(
            "select * from events order by id desc limit ?", [limit])]
