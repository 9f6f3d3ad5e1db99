"""What one apply does on a pool thread (the loop's thread only starts it and records it).

:func:`apply_result` takes an accepted result (events.py's :class:`Accepted`) and returns an
:class:`~bfc.coordinator.service.events.ApplyOutcome`:
1. the spot-check, if the result was picked for one (verification.py): the batch is rolled
   out here and compared bit for bit, and the run applies this process's own trajectories
   either way;
2. the logging team, kept first when its generation is one kept for replays (11.5 KB);
3. the apply itself (critics, scoring, CEM), then the run's next batch: rolled out here too
   when ``chained`` (the batch never needs the queue), else encoded for the wire here, off the
   loop's thread, unless local rollout threads will take the batch object.
The kernels release the GIL, so applies of different runs go on at once. An exception in one
run fails that run only.
"""

from __future__ import annotations

import dataclasses
import logging

from bfc.common.trajectories import Trajectories
from bfc.coordinator.run import Run
from bfc.coordinator.science.pieces import Split
from bfc.coordinator.service.events import Accepted, ApplyOutcome, Prepared
from bfc.coordinator.service.rollout_threads import roll_out
from bfc.coordinator.service.verification import same_trajectories

log = logging.getLogger("bfc.coordinator")


@dataclasses.dataclass(frozen=True)
class ApplySettings:
    experiment: str  #: for encoding the next batch
    replay_every: int  #: keep the logging team of every K-th generation (and of the last)
    encode_next: bool  #: encode the next batch here (no local threads will take it)


def apply_result(accepted: Accepted, split: Split | None, chained: bool,
                 settings: ApplySettings) -> ApplyOutcome:
    run, trajectories, checked = accepted.run, accepted.trajectories, None
    if accepted.check is not None:
        try:
            own = roll_out(accepted.check, split)
        except Exception as error:  # a bug here must not take the other runs down
            log.exception("run %d: the spot-check rollout failed", run.run_id)
            return ApplyOutcome(error=error)
        checked = same_trajectories(own, trajectories)
        trajectories = own
    team = None
    generation = run.step - 1
    every = settings.replay_every
    if generation >= 0 and every > 0 and (
        generation % every == 0 or generation == run.config.generations - 1
    ):
        team = (generation, *run.logging_team())
    outcome = _apply_step(run, trajectories, split, chained, settings)
    return dataclasses.replace(outcome, logging_team=team, checked=checked,
                               worker_id=accepted.worker_id)


def _apply_step(run: Run, trajectories: Trajectories, split: Split | None, chained: bool,
                settings: ApplySettings) -> ApplyOutcome:
    try:
        record = run.apply(trajectories, split)
        if run.finished:
            return ApplyOutcome(record=record)
        prepared = Prepared(run, run.next_batch())
    except Exception as error:  # a bug in one run must not take the other runs down
        log.exception("run %d failed at step %d", run.run_id, run.step)
        return ApplyOutcome(error=error)
    if not chained:
        if settings.encode_next:
            prepared.wire(settings.experiment)
        return ApplyOutcome(record=record, prepared=prepared)
    try:
        rolled = roll_out(prepared.batch, split)
    except Exception as error:  # counted as a failed try; the queue tries it again
        return ApplyOutcome(record=record, prepared=prepared, rollout_error=error)
    return ApplyOutcome(record=record, prepared=prepared, rolled=rolled)
