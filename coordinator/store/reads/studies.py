"""Reads of a study's design and decisions (store/schema.py migration 5): which experiments
decide their seeds, by what design, and every round a comparison was evaluated at."""

from __future__ import annotations

import json
from typing import Any

from bfc.coordinator.store.reads.sql import table_names


class Studies:
    """Reads of ``self.db``'s ``studies`` and ``decisions`` tables (none in a database made
    before them: no study, no decision)."""

    db: Any

    def study_designs(self) -> dict[str, dict[str, Any]]:
        """experiment id -> its [decide] design (JSON data), for experiments that decide."""
        if "studies" not in table_names(self.db):
            return {}
        return {row["experiment_id"]: json.loads(row["design"])
                for row in self.db.query("select experiment_id, design from studies")}

    def decisions(self, experiment_id: str | None = None) -> list[dict[str, Any]]:
        """Every decision row (of one experiment, if given), in the order they were made."""
        if "decisions" not in table_names(self.db):
            return []
        where, arguments = ("where experiment_id = ?", [experiment_id]) if experiment_id \
            else ("", [])
        return [dict(row) for row in self.db.query(
            f"select * from decisions {where} order by id", arguments)]
