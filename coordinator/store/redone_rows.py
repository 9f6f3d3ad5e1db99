"""Generations computed again are checked against the stored rows, never written twice.

A run continues from its latest checkpoint after a resume, a lost lease of a joined process
or a coordinator that stopped without writing its last rows; the generations between that
checkpoint and the last stored row are computed again. Runs are deterministic, so each such
row must equal the stored one in every deterministic column (train_seconds is wall time):
:func:`check_redone` verifies it inside the flush's transaction and passes on only the rows
not stored yet. A mismatch keeps the stored row, is logged, and becomes a ``row_mismatch``
event; with this the claim "a resumed run's rows are identical to an uninterrupted run's" is
checked at every resume, not hoped for.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

log = logging.getLogger("bfc.coordinator")

#: a generations row's columns after run_id, in order (GenerationRecord's fields)
GENERATION_COLUMNS = ("generation", "score", "trace_lambda", "mean_fitness", "best_fitness",
                      "mean_return", "best_return", "critic_f", "critic_error", "train_seconds")
#: the columns of a generations row that are a function of the run's config and seed
DETERMINISTIC_FIELDS = ("score", "trace_lambda", "mean_fitness", "best_fitness", "mean_return",
                        "best_return", "critic_f", "critic_error")


def check_redone(
    db: Any, rows: list[tuple], stored_through: dict[int, int],
    mismatch_event: Callable[[str, int], dict[str, Any]],
) -> tuple[list[tuple], int, int, dict[int, int]]:
    """Inside a write transaction of ``db``: of ``rows`` ((run_id, *GENERATION_COLUMNS)
    tuples), those not stored yet; how many of the others equal the stored rows and how many
    differ; and each run's highest generation once the new rows are stored.

    ``stored_through`` (run id -> highest generation known stored, -1 for none) is not
    changed: the caller applies the returned map after the commit, so that a transaction
    rolled back (a locked or full database) leaves it true. A mismatch inserts the event
    ``mismatch_event(detail, run_id)`` in the same transaction."""
    new_rows = []
    verified = mismatched = 0
    through = dict(stored_through)
    pending: dict[tuple[int, int], tuple] = {}  # the new rows of this flush, by key
    for row in rows:
        run_id, generation = row[0], row[1]
        if run_id not in through:
            stored = next(db.query(
                "select max(generation) as g from generations where run_id = ?", [run_id]))
            through[run_id] = -1 if stored["g"] is None else stored["g"]
        if generation > through[run_id]:
            through[run_id] = generation
            pending[(run_id, generation)] = row
            new_rows.append(row)
            continue
        # Computed twice in one flush (a run taken up again while its rows waited in memory)
        # or stored already: compare with that row.
        earlier = pending.get((run_id, generation))
        if earlier is not None:
            stored = dict(zip(GENERATION_COLUMNS, earlier[1:], strict=True))
        else:
            stored = next(db.query(
                "select * from generations where run_id = ? and generation = ?",
                [run_id, generation]), None)
        if stored is None:  # a gap: not stored after all
            pending[(run_id, generation)] = row
            new_rows.append(row)
            continue
        values = dict(zip(GENERATION_COLUMNS, row[1:], strict=True))
        differing = [name for name in DETERMINISTIC_FIELDS if stored[name] != values[name]]
        if not differing:
            verified += 1
            continue
        mismatched += 1
        detail = (f"generation {generation} computed again differs from the stored "
                  f"row in {', '.join(differing)}; the stored row is kept")
        log.error("run %d: %s", run_id, detail)
        db["events"].insert(mismatch_event(detail, run_id))
    return new_rows, verified, mismatched, through
