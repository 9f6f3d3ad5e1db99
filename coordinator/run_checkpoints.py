"""A Run to and from the store's bytes: its checkpoint, its final state, and resuming it.

The store serialises a run's state (store/checkpoint.py, store/final_state.py) and knows
nothing of the run engine; this module, beside the engine, makes those bytes of a
:class:`~bfc.coordinator.run.Run` and a Run of them again. It is what the service and the
commands use: ``resume``, ``start`` continuing an unfinished run of the same config, every
lease of a run (coordinator/service/run_lending.py) and the checks of a joined process's spans.
Rows stored after a checkpoint are not deleted when a run resumes from it: the run is
deterministic, so the generations computed again must equal them, and the store checks that
they do instead of writing them twice (store/redone_rows.py;
tests/end_to_end/test_resume_is_exact.py, tests/store/test_unwritable_database.py).
"""

from __future__ import annotations

import logging

from bfc.common.errors import BfcError, RunStateError
from bfc.coordinator.run import Run
from bfc.coordinator.run_records import RunConfig
from bfc.coordinator.store.checkpoint import (
    CHECKPOINT_FORMAT,
    decode_state,
    encode_state,
    staggered_clock,
    staggered_clocks,
    state_digest,
)
from bfc.coordinator.store.final_state import encode_final
from bfc.coordinator.store.run_config import config_from_json

__all__ = ["CHECKPOINT_FORMAT", "dump", "dump_final", "load", "restore_run", "staggered_clock",
           "staggered_clocks", "state_digest"]

log = logging.getLogger("bfc.coordinator")


def dump(run: Run) -> bytes:
    """The run's full state as bytes (store/checkpoint.py's format)."""
    return encode_state(run.config, run.state())


def load(run_id: int, config: RunConfig, blob: bytes) -> Run:
    """A Run restored from ``dump``'s bytes. Every part is checked first
    (store/checkpoint_checks.py): any blob that is not a sane checkpoint of ``config`` raises
    RunStateError, with one line naming the run and the fault, and nothing else."""
    return Run.from_state(run_id, config, decode_state(run_id, config, blob))


def dump_final(run: Run) -> bytes:
    """The completed run's final distributions and evaluation (store/final_state.py)."""
    return encode_final(run.config, run.state())


def restore_run(run_id: int, config_text: str, blob: bytes | None) -> Run:
    """The run of the stored config, at the checkpoint ``blob`` (None: generation 0)."""
    try:
        config = config_from_json(config_text)
    except (TypeError, ValueError, BfcError) as error:
        raise RunStateError(f"run {run_id}: stored config is unreadable ({error})") from None
    if blob is None:
        log.debug("run %d has no checkpoint; it starts at generation 0", run_id)
        return Run(run_id, config)
    run = load(run_id, config, blob)
    log.info("run %d continues from its checkpoint, %d of %d generations done", run_id,
             run.generations_done, config.generations)
    return run
