"""Every read of a results database, in one reader (docs/design.md §4.6).

:class:`~.reader.Reads` holds every query over the tables, by purpose: the queue of runs
(run_queue.py), runs and experiments (runs_and_events.py), scores and rows (scores.py) and the
replay tables (replays.py). The writer, ResultsStore, reads through it; ``bfc-results`` opens a
file read-only (:func:`~.reader.open_read_only`) and gets a :class:`~.reader.ResultsReader`,
the same reads over a ``mode=ro`` connection. Nothing here writes.
"""

from bfc.coordinator.store.reads.reader import Reads, ResultsReader, open_read_only
from bfc.coordinator.store.reads.runs_and_events import (
    RECENT_WINDOW,
    recent_mean_score,
    run_summaries,
)
from bfc.coordinator.store.reads.sql import finite

__all__ = ["RECENT_WINDOW", "Reads", "ResultsReader", "finite", "open_read_only",
           "recent_mean_score", "run_summaries"]
