"""Writes of a study that decides its seeds (store/schema.py migration 5): its design, once,
and each round at which a comparison was evaluated, once (a round evaluated again, after a
resume, writes nothing: the same runs give the same point).

Rare writes, outside the service loop's buffered flushes, made through the store's own
transaction and writer claim (ResultsStore.write_waiting).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from typing import Any

from bfc.coordinator.store.schema import now_text


def save_design(store, design: dict[str, Any]) -> None:
    """Record the experiment's design (JSON data), unless it has one."""
    store.write_waiting(lambda: store.db["studies"].insert(
        {"experiment_id": store.experiment_id, "design": json.dumps(design, sort_keys=True),
         "created_at": now_text()}, ignore=True))


def _finite(value: float | None) -> float | None:
    return value if value is not None and math.isfinite(value) else None


def add_decisions(store, rows: Iterable[dict[str, Any]]) -> int:
    """Record each row (arm, baseline, seeds, mean, lower, upper, state) not recorded yet for
    this experiment; the number recorded."""
    stamp = now_text()
    body = [{"experiment_id": store.experiment_id, "arm": row["arm"],
             "baseline": row["baseline"], "seeds": row["seeds"], "mean": _finite(row["mean"]),
             "lower": _finite(row["lower"]), "upper": _finite(row["upper"]),
             "state": row["state"], "made_at": stamp} for row in rows]
    if not body:
        return 0
    known = {(row["arm"], row["baseline"], row["seeds"])
             for row in store.decisions(store.experiment_id)}
    fresh = [row for row in body if (row["arm"], row["baseline"], row["seeds"]) not in known]
    if fresh:
        store.write_waiting(lambda: store.db["decisions"].insert_all(fresh))
    return len(fresh)
