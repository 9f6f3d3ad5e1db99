"""The runs a coordinator process holds in memory: a small collection the loop owns.

:class:`HeldRuns` keeps the runs in memory, which of them are being applied on a pool thread
(their state is not consistent then), and when each was last checkpointed. The service loop
(loop.py) is its only writer; the rewinds (rewinds.py) see it through three methods
(:class:`~bfc.coordinator.service.rewinds.RunsHeld`): ``run_of``, ``is_applying`` and
``replace_run``.
"""

from __future__ import annotations

from collections.abc import Iterator

from bfc.coordinator import run_checkpoints as checkpoint
from bfc.coordinator.run import Run


class HeldRuns:
    """Runs in memory by id; the ones mid-apply; their checkpoint clocks."""

    def __init__(self, checkpoint_seconds: float) -> None:
        self.checkpoint_seconds = checkpoint_seconds
        self.runs: dict[int, Run] = {}
        self.applying: set[int] = set()  #: runs being applied on a pool thread
        self._checkpointed: dict[int, float] = {}  # run -> when its last checkpoint was queued

    def __len__(self) -> int:
        return len(self.runs)

    def __iter__(self) -> Iterator[Run]:
        return iter(list(self.runs.values()))

    # -- what rewinds.py sees (rewinds.RunsHeld) --------------------------------------------

    def run_of(self, run_id: int) -> Run | None:
        return self.runs.get(run_id)

    def is_applying(self, run_id: int) -> bool:
        return run_id in self.applying

    def replace_run(self, run: Run) -> None:
        self.runs[run.run_id] = run

    # -- the loop's -------------------------------------------------------------------------

    def add(self, run: Run, now: float) -> None:
        """Hold ``run``; its first checkpoint is due at a staggered time (store/checkpoint.py),
        so runs taken together are not all saved at once."""
        self.runs[run.run_id] = run
        self._checkpointed[run.run_id] = checkpoint.staggered_clock(
            run.run_id, self.checkpoint_seconds, now)

    def remove(self, run: Run) -> None:
        del self.runs[run.run_id]
        self._checkpointed.pop(run.run_id, None)

    def due_checkpoints(self, now: float, everything: bool = False
                        ) -> Iterator[tuple[Run, bytes]]:
        """(run, its checkpoint) for each run whose last one is older than
        ``checkpoint_seconds`` (each unfinished run when ``everything``), skipping the runs
        mid-apply; each is counted as saved now."""
        for run in list(self.runs.values()):
            if run.run_id not in self.applying:
                saved = self.checkpoint_of(run, now, everything)
                if saved is not None:
                    yield run, saved

    def checkpoint_of(self, run: Run, now: float, everything: bool = False) -> bytes | None:
        """The run's checkpoint if one is due (counted as saved now), else None; the run must
        not be mid-apply."""
        if run.finished or run.run_id not in self._checkpointed:
            return None
        if everything or now - self._checkpointed[run.run_id] >= self.checkpoint_seconds:
            self._checkpointed[run.run_id] = now
            return checkpoint.dump(run)
        return None
