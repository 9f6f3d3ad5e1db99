"""Reads of the replay tables: the stored logging teams and final distributions.

The tables exist from their schema versions on (``final_states``: 2, ``logging_teams``: 3); an
older database simply has none, and these reads then return nothing.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from bfc.common.constants import N_MOVES, N_OBS, N_ROVERS, N_TARGET_TYPES
from bfc.coordinator.store.reads.sql import table_names


class Replays:
    """Reads of ``self.db``'s logging_teams and final_states."""

    db: Any

    def replay_generations(self, run_id: int) -> list[int]:
        """The generations of the run whose logging team is stored."""
        if "logging_teams" not in table_names(self.db):
            return []
        return [row[0] for row in self.db.execute(
            "select generation from logging_teams where run_id = ? order by generation",
            [run_id])]

    def logging_team(self, run_id: int,
                     generation: int) -> tuple[np.ndarray, np.ndarray, int] | None:
        """(float32[4, 80, 5], float32[4, 80, 4], episode seed) of a stored logging team."""
        if "logging_teams" not in table_names(self.db):
            return None
        rows = self.db.execute(
            "select move_policies, target_policies, seed from logging_teams "
            "where run_id = ? and generation = ?", [run_id, generation]).fetchall()
        if not rows:
            return None
        move, target, seed = rows[0]
        return (np.frombuffer(move, np.float32).reshape(N_ROVERS, N_OBS, N_MOVES),
                np.frombuffer(target, np.float32).reshape(N_ROVERS, N_OBS, N_TARGET_TYPES),
                int(seed))

    def final_distributions(self, run_id: int) -> tuple[np.ndarray, np.ndarray] | None:
        """(float64[4, 80, 5], float64[4, 80, 4]) Dirichlet parameters at the run's end: from
        the final state a completed run keeps in place of its checkpoint (final_state.py)."""
        from bfc.coordinator.store.final_state import load_final

        if "final_states" not in table_names(self.db):
            return None
        rows = self.db.execute(
            "select state from final_states where run_id = ?", [run_id]).fetchall()
        if not rows:
            return None
        final = load_final(rows[0][0])
        return final["move_alpha"], final["target_alpha"]

    def replay_bytes(self) -> dict[int, int]:
        """run id -> bytes of its stored replay data (logging teams and final
        distributions)."""
        tables = table_names(self.db)
        sizes: dict[int, int] = {}
        if "logging_teams" in tables:
            for run_id, size in self.db.execute(
                    "select run_id, sum(length(move_policies) + length(target_policies) + "
                    "length(seed) + 16) from logging_teams group by run_id"):
                sizes[run_id] = int(size)
        if "final_states" in tables:
            for run_id, size in self.db.execute(
                    "select run_id, length(state) from final_states"):
                sizes[run_id] = sizes.get(run_id, 0) + int(size)
        return sizes
