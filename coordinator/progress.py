"""Progress of long runs on the terminal (rich), and plain log lines when not a terminal."""

from __future__ import annotations

import time
from pathlib import Path
from types import TracebackType

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from bfc.common.constants import CONVERGED_WINDOW
from bfc.coordinator.service.options import Progress as ServiceProgress


class ProgressDisplay:
    """One bar for all generations of all runs, with workers and the latest scores."""

    def __init__(
        self, run_ids: list[int], total: int, enabled: bool, experiment_id: str, listen: str,
        db_path: Path,
    ) -> None:
        self.run_ids = run_ids
        runs = run_ids
        self.enabled = enabled
        self.console = Console(stderr=True, soft_wrap=True)
        self.total = total  #: generations of every run
        self._started = time.monotonic()
        self._last_line = 0.0
        self._progress: Progress | None = None
        self._task = None
        self._scores: dict[int, list[float]] = {}
        if enabled:
            self.console.print(
                f"[bold]bfc[/] experiment {experiment_id}: {len(runs)} run(s), listening on "
                f"{listen}, results in {db_path}"
            )

    def __enter__(self) -> ProgressDisplay:
        if self.enabled and self.console.is_terminal:
            self._progress = Progress(
                TextColumn("[bold]{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[rate]} gen/s"),
                TimeRemainingColumn(),
                TextColumn("{task.fields[info]}"),
                console=self.console,
            )
            self._progress.start()
            self._task = self._progress.add_task("generations", total=self.total, rate="-", info="")
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        value: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        if self._progress is not None:
            self._progress.stop()

    def update(self, progress: ServiceProgress) -> None:
        if not self.enabled:
            return
        done = sum(progress.done.values())
        elapsed = max(1e-9, time.monotonic() - self._started)
        rate = f"{done / elapsed:.0f}"
        scores = list(progress.last_score.values())
        mean_score = f"{sum(scores) / len(scores):.2f}" if scores else "-"
        workers = f"workers {progress.local_threads} local + {progress.workers} remote"
        if progress.members:
            workers += f", {len(progress.members) + 1} coordinator processes"
        info = f"{workers}  latest score (mean over runs) {mean_score}"
        if self._progress is not None:
            self._progress.update(self._task, completed=done, rate=rate, info=info)
        elif time.monotonic() - self._last_line >= 10.0 or done == self.total:
            self._last_line = time.monotonic()
            self.console.print(f"{done}/{self.total} generations, {rate} gen/s, {info}")

    def summary(self, db_path: Path) -> None:
        """Each run's converged score (SPEC 5: mean of the last 250 logged scores)."""
        if not self.enabled:
            return
        from bfc.coordinator.store.queries import run_summaries
        from bfc.coordinator.store.results_store import open_database

        db = open_database(db_path)
        try:
            ids = set(self.run_ids)
            for row in run_summaries(db):
                if row["run_id"] in ids:
                    self.console.print(
                        f"run {row['run_id']}: {row['variant']} seed {row['seed']} "
                        f"{row['status']}, {row['generations']} generations, converged score "
                        f"(last {CONVERGED_WINDOW}) {row['converged_score']:.3f}"
                    )
        finally:
            db.close()
