"""Loading unfinished runs back from the results database (``bfc-coordinator resume``).

A run resumes from its last checkpoint (or from the start if it has none). Rows written after
that checkpoint are deleted and recomputed: the run is deterministic, so the recomputed rows are
identical and the final table equals an uninterrupted run's (tests/test_resume.py).
"""

from __future__ import annotations

import json
import logging

import sqlite_utils

from common.errors import RunStateError
from coordinator import checkpoint
from coordinator.records import RunConfig
from coordinator.run import Run

log = logging.getLogger("bfc.coordinator")
UNFINISHED = ("running", "interrupted")


def load_unfinished_runs(db: sqlite_utils.Database) -> list[Run]:
    """Every run whose status is running or interrupted, at its last checkpoint."""
    runs = []
    rows = list(
        db.query("select id, config from runs where status in (?, ?) order by id", list(UNFINISHED))
    )
    for row in rows:
        run_id = int(row["id"])
        try:
            config = RunConfig(**json.loads(row["config"]))
        except (TypeError, ValueError) as error:
            raise RunStateError(f"run {run_id}: stored config is unreadable ({error})") from None
        blob = next(db.query("select state from checkpoints where run_id = ?", [run_id]), None)
        if blob is None:
            run = Run(run_id, config)
            log.info("run %d has no checkpoint; starting it again from generation 0", run_id)
        else:
            run = checkpoint.load(run_id, config, blob["state"])
            log.info("run %d resumes at step %d", run_id, run.step)
        # Rows from generation step - 1 on are recomputed (the row of generation step - 1 is
        # completed by the logging episode of step `step`).
        with db.atomic():
            db.execute(
                "delete from generations where run_id = ? and generation >= ?",
                [run_id, max(0, run.step - 1)],
            )
        runs.append(run)
    return runs
