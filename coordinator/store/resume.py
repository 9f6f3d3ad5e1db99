"""Loading unfinished runs back from the results database (``bfc-coordinator resume``).

A run resumes from its last checkpoint (or from the start if it has none). Rows written after
that checkpoint are deleted and recomputed: the run is deterministic, so the recomputed rows are
identical and the final table equals an uninterrupted run's (tests/test_resume.py).
"""

from __future__ import annotations

import logging

from bfc.common.errors import BfcError, RunStateError
from bfc.coordinator.records import RunConfig
from bfc.coordinator.run import Run
from bfc.coordinator.store import checkpoint
from bfc.coordinator.store.results_store import ResultsStore
from bfc.coordinator.store.run_config import config_from_json

log = logging.getLogger("bfc.coordinator")


def load_unfinished_runs(store: ResultsStore, only: set[int] | None = None) -> list[Run]:
    """Every run whose status is running or interrupted (of ``only`` if given), at its last
    checkpoint."""
    runs = []
    for run_id, config_text, blob in store.unfinished_runs():
        if only is not None and run_id not in only:
            continue
        try:
            config: RunConfig = config_from_json(config_text)
        except (TypeError, ValueError, BfcError) as error:
            raise RunStateError(f"run {run_id}: stored config is unreadable ({error})") from None
        if blob is None:
            run = Run(run_id, config)
            log.info("run %d has no checkpoint; starting it again from generation 0", run_id)
        else:
            run = checkpoint.load(run_id, config, blob)
            log.info("run %d resumes at step %d", run_id, run.step)
        # Rows from generation step - 1 on are recomputed (the row of generation step - 1 is
        # completed by the logging episode of step `step`).
        store.discard_generations_from(run_id, max(0, run.step - 1))
        runs.append(run)
    return runs
