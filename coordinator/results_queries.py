"""Read-only queries over the results database, shared by ``bfc-results`` and the CLI."""

from __future__ import annotations

from typing import Any

import sqlite_utils

from common.constants import CONVERGED_WINDOW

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


def run_summaries(db: sqlite_utils.Database) -> list[dict[str, Any]]:
    """One dict per run: ids, variant, seed, status, generations done and converged score
    (the mean logged score over the last 250 generations, or over those that exist)."""
    return [dict(row) for row in db.query(_RUN_SUMMARY_SQL)]
