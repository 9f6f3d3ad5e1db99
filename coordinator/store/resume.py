"""Runs back from the results database: at their latest checkpoint, or from the start.

Used by ``bfc-coordinator resume``, by ``start`` continuing an unfinished run of the same
config, and by every lease of a run (coordinator/service/owner.py). Rows stored after that
checkpoint are not deleted: the run is deterministic, so the generations computed again must
equal them, and the store checks that they do instead of writing them twice
(store/redone_rows.py; tests/end_to_end/test_resume_is_exact.py,
tests/store/test_unwritable_database.py).
"""

from __future__ import annotations

import logging

from bfc.common.errors import BfcError, RunStateError
from bfc.coordinator.run import Run
from bfc.coordinator.store import checkpoint
from bfc.coordinator.store.run_config import config_from_json

log = logging.getLogger("bfc.coordinator")


def restore_run(run_id: int, config_text: str, blob: bytes | None) -> Run:
    """The run of the stored config, at the checkpoint ``blob`` (None: generation 0)."""
    try:
        config = config_from_json(config_text)
    except (TypeError, ValueError, BfcError) as error:
        raise RunStateError(f"run {run_id}: stored config is unreadable ({error})") from None
    if blob is None:
        log.info("run %d has no checkpoint; it starts at generation 0", run_id)
        return Run(run_id, config)
    run = checkpoint.load(run_id, config, blob)
    log.info("run %d continues from step %d", run_id, run.step)
    return run
