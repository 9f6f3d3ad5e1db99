"""The read-only queries of the report, the live page and the replays (bfc-results report,
serve, replay). Functions over an open :class:`ResultsReader`; nothing here writes.

The replay tables (``logging_teams``, schema 3; ``final_states``, schema 2) exist from those
versions on; an older database simply has none, and these functions then return nothing.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from bfc.common.constants import N_MOVES, N_OBS, N_ROVERS, N_TARGET_TYPES
from bfc.coordinator.store.queries import ResultsReader, finite


def _tables(reader: ResultsReader) -> set[str]:
    return {row["name"] for row in reader.db.query(
        "select name from sqlite_master where type = 'table'")}


def run_row(reader: ResultsReader, run_id: int) -> dict[str, Any] | None:
    """The run's row of ``runs`` (config as JSON text), or None."""
    rows = list(reader.db.query("select * from runs where id = ?", [run_id]))
    return dict(rows[0]) if rows else None


def experiments(reader: ResultsReader) -> list[dict[str, Any]]:
    """Every experiment: id, created_at, command, code_version, host."""
    if "experiments" not in _tables(reader):
        return []
    return [dict(row) for row in reader.db.query("select * from experiments order by created_at")]


def events(reader: ResultsReader, limit: int = 200) -> list[dict[str, Any]]:
    """The latest events (worker joins and losses, re-queues, failures), newest first."""
    if "events" not in _tables(reader):
        return []
    return [dict(row) for row in reader.db.query(
        "select * from events order by id desc limit ?", [limit])]


def run_columns(
    reader: ResultsReader, run_id: int, columns: tuple[str, ...] = ("score",)
) -> np.ndarray:
    """float64[len(columns), generations] of the run's rows, generation order; NaN where a
    value is NULL or not a finite number."""
    allowed = {"score", "critic_f", "critic_error", "mean_return", "best_return", "trace_lambda"}
    if not set(columns) <= allowed:
        raise ValueError(f"unknown columns {set(columns) - allowed}")
    rows = reader.db.execute(
        f"select {', '.join(finite(column) for column in columns)} from generations "
        "where run_id = ? order by generation", [run_id]).fetchall()
    if not rows:
        return np.zeros((len(columns), 0))
    return np.array(rows, dtype=float).T


def generation_score(reader: ResultsReader, run_id: int, generation: int) -> float | None:
    """The generation's logged score; None if missing or not a finite number."""
    rows = reader.db.execute(
        f"select {finite('score')} from generations where run_id = ? and generation = ?",
        [run_id, generation]).fetchall()
    return None if not rows else rows[0][0]


def replay_generations(reader: ResultsReader, run_id: int) -> list[int]:
    """The generations of the run whose logging team is stored."""
    if "logging_teams" not in _tables(reader):
        return []
    return [row[0] for row in reader.db.execute(
        "select generation from logging_teams where run_id = ? order by generation", [run_id])]


def logging_team(
    reader: ResultsReader, run_id: int, generation: int
) -> tuple[np.ndarray, np.ndarray, int] | None:
    """(float32[4, 80, 5], float32[4, 80, 4], episode seed) of a stored logging team."""
    if "logging_teams" not in _tables(reader):
        return None
    rows = reader.db.execute(
        "select move_policies, target_policies, seed from logging_teams "
        "where run_id = ? and generation = ?", [run_id, generation]).fetchall()
    if not rows:
        return None
    move, target, seed = rows[0]
    return (np.frombuffer(move, np.float32).reshape(N_ROVERS, N_OBS, N_MOVES),
            np.frombuffer(target, np.float32).reshape(N_ROVERS, N_OBS, N_TARGET_TYPES),
            int(seed))


def final_distributions(
    reader: ResultsReader, run_id: int
) -> tuple[np.ndarray, np.ndarray] | None:
    """(float64[4, 80, 5], float64[4, 80, 4]) Dirichlet parameters at the run's end: from the
    final state a completed run keeps in place of its checkpoint (store/final_state.py)."""
    from bfc.coordinator.store.final_state import load_final

    if "final_states" not in _tables(reader):
        return None
    rows = reader.db.execute(
        "select state from final_states where run_id = ?", [run_id]).fetchall()
    if not rows:
        return None
    final = load_final(rows[0][0])
    return final["move_alpha"], final["target_alpha"]


def replay_bytes(reader: ResultsReader) -> dict[int, int]:
    """run id -> bytes of its stored replay data (logging teams and final distributions)."""
    tables = _tables(reader)
    sizes: dict[int, int] = {}
    if "logging_teams" in tables:
        for run_id, size in reader.db.execute(
                "select run_id, sum(length(move_policies) + length(target_policies) + "
                "length(seed) + 16) from logging_teams group by run_id"):
            sizes[run_id] = int(size)
    if "final_states" in tables:
        for run_id, size in reader.db.execute(
                "select run_id, length(state) from final_states"):
            sizes[run_id] = sizes.get(run_id, 0) + int(size)
    return sizes


def progress(reader: ResultsReader) -> list[dict[str, Any]]:
    """Per run: id, variant, seed, sensing, status, generations done and planned, updated_at
    (cheap: no scan of ``generations``; for the live page's frequent polls)."""
    return [dict(row) for row in reader.db.query(
        "select id as run_id, variant, seed, sensing, status, generations_done, generations, "
        "updated_at from runs order by id")]


def data_version(reader: ResultsReader) -> tuple:
    """Changes whenever the coordinator commits: the runs' progress, cheaply."""
    row = reader.db.execute(
        "select count(*), coalesce(sum(generations_done), 0), max(updated_at) from runs"
    ).fetchone()
    return tuple(row)
