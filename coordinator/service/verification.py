"""Results checked, not trusted: spot-checks of remote workers, quarantine, and rewinds.

Rollouts are deterministic (a batch carries its seeds), so the coordinator can roll any batch
out again and compare the trajectories bit for bit. :class:`WorkerTrust` decides which remote
results are checked that way before they are applied: every one of a worker's first
``probation`` results, then a random ``fraction`` (drawn from the operating system's random
source, so a worker cannot tell which of its results will be checked). A checked result is
applied from the coordinator's own rollout, so a wrong one never reaches a run. A mismatch
quarantines the worker: its results are refused from then on, and its leases go back to the
queue.

A result that was not checked was applied as the worker sent it. :class:`RunHistory` records,
per run, which workers' unchecked results it applied and at which step, and keeps a few
snapshots (serialised run states) taken just before such applies. When a worker is
quarantined, each run that applied one of its unchecked results is rewound to the latest
snapshot before the first of them (or to generation 0 when none is that old) and computed
again; determinism makes the recomputed rows exact (docs/design.md §3.3).

What this costs is measured in bench/README.md ("spot checks"): one rollout on the
coordinator per checked batch.
"""

from __future__ import annotations

import logging
import random
from dataclasses import dataclass, field

import numpy as np

from bfc.common.trajectories import Trajectories

log = logging.getLogger("bfc.coordinator")

#: every result of a worker's first batches is checked before it is applied
PROBATION_RESULTS = 8
#: after probation, the share of a worker's results checked before they are applied
SPOT_CHECK_FRACTION = 1 / 16
#: snapshots kept per run, and how far apart (in seconds) they are taken at most
SNAPSHOTS_PER_RUN = 3
SNAPSHOT_SECONDS = 20.0


def same_trajectories(first: Trajectories, second: Trajectories) -> bool:
    """Bit for bit: every array of the one equals the other's, shape and dtype included."""
    return all(
        a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a, b)
        for a, b in ((first.obs, second.obs), (first.moves, second.moves),
                     (first.targets, second.targets), (first.rewards, second.rewards))
    )


class WorkerTrust:
    """Which remote workers' results are checked, and which workers are quarantined."""

    def __init__(self, probation: int = PROBATION_RESULTS,
                 fraction: float = SPOT_CHECK_FRACTION,
                 chooser: random.Random | None = None) -> None:
        if probation < 0 or not 0.0 <= fraction <= 1.0:
            raise ValueError("probation must be >= 0 and the fraction in [0, 1]")
        self.probation = probation
        self.fraction = fraction
        self._chooser = chooser or random.SystemRandom()
        self.received: dict[str, int] = {}
        self.passed: dict[str, int] = {}
        self.quarantined: dict[str, str] = {}  #: worker -> why
        self.checks = 0  #: results checked (rolled out again here)

    def should_check(self, worker_id: str) -> bool:
        """Decide for the worker's next result (call once per result)."""
        seen = self.received.get(worker_id, 0)
        self.received[worker_id] = seen + 1
        check = seen < self.probation or self._chooser.random() < self.fraction
        self.checks += check
        return check

    def record_pass(self, worker_id: str) -> None:
        self.passed[worker_id] = self.passed.get(worker_id, 0) + 1

    def is_quarantined(self, worker_id: str) -> bool:
        return worker_id in self.quarantined

    def quarantine(self, worker_id: str, reason: str) -> bool:
        """True the first time (the caller logs it and re-queues the worker's batches)."""
        if worker_id in self.quarantined:
            return False
        self.quarantined[worker_id] = reason
        return True


@dataclass
class _Record:
    #: (step, serialised run state), oldest first
    snapshots: list[tuple[int, bytes]] = field(default_factory=list)
    last_snapshot: float = float("-inf")
    #: worker -> the first step at which the run applied its unchecked result
    first_unchecked: dict[str, int] = field(default_factory=dict)


class RunHistory:
    """Per run: whose unchecked results it applied since when, and snapshots to rewind to."""

    def __init__(self, keep: int = SNAPSHOTS_PER_RUN,
                 snapshot_seconds: float = SNAPSHOT_SECONDS) -> None:
        self.keep = keep
        self.snapshot_seconds = snapshot_seconds
        self._runs: dict[int, _Record] = {}
        #: finished runs that applied unchecked results: run id -> their workers
        self.finished: dict[int, set[str]] = {}

    def before_unchecked(self, run_id: int, step: int, worker_id: str, now: float,
                         dump) -> None:
        """Called just before the run applies, at ``step``, an unchecked result of
        ``worker_id``; ``dump()`` serialises the run's state (called when a snapshot is due:
        at most every ``snapshot_seconds`` per run)."""
        record = self._runs.setdefault(run_id, _Record())
        record.first_unchecked.setdefault(worker_id, step)
        if now - record.last_snapshot >= self.snapshot_seconds:
            record.snapshots.append((step, dump()))
            del record.snapshots[:-self.keep]
            record.last_snapshot = now

    def runs_with(self, worker_id: str) -> list[int]:
        """Runs in memory that applied an unchecked result of ``worker_id``."""
        return [run_id for run_id, record in self._runs.items()
                if worker_id in record.first_unchecked]

    def rewind_point(self, run_id: int, worker_id: str) -> tuple[int, bytes | None]:
        """(step, state) to go back to so that no result of ``worker_id`` remains applied:
        the latest snapshot at or before its first unchecked step; (0, None) is the start."""
        record = self._runs[run_id]
        first = record.first_unchecked[worker_id]
        usable = [snapshot for snapshot in record.snapshots if snapshot[0] <= first]
        return usable[-1] if usable else (0, None)

    def rewound(self, run_id: int, step: int) -> None:
        """The run went back to ``step``: what it applied after that is gone."""
        record = self._runs[run_id]
        record.snapshots = [snapshot for snapshot in record.snapshots if snapshot[0] <= step]
        record.first_unchecked = {worker: first for worker, first in
                                  record.first_unchecked.items() if first < step}
        record.last_snapshot = float("-inf")

    def finish(self, run_id: int) -> None:
        """The run is done here; remember only whose unchecked results it holds."""
        record = self._runs.pop(run_id, None)
        if record is not None and record.first_unchecked:
            self.finished[run_id] = set(record.first_unchecked)

    def forget(self, run_id: int) -> None:
        self._runs.pop(run_id, None)
        self.finished.pop(run_id, None)
