"""Reads of the generations and evaluations tables: rows, scores, curves, evaluations.

A numeric value that is not a finite number reads as missing (NaN in an array, None in a
dict) wherever it would enter a mean (sql.finite).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from bfc.coordinator.store.reads.sql import GENERATION_OK, finite

#: the generations columns a curve may plot (run_columns)
CURVE_COLUMNS = {"score", "critic_f", "critic_error", "mean_return", "best_return",
                 "trace_lambda"}


class Scores:
    """Reads of ``self.db``'s generations and evaluations."""

    db: Any

    def generation_rows(self, run_id: int) -> list[dict[str, Any]]:
        """Every column of the run's generations rows, in generation order; a numeric column
        holding text or a blob reads as None (+-inf stay, as stored)."""
        columns = [f"case when typeof({column.name}) in ('integer', 'real', 'null') then "
                   f"{column.name} end as {column.name}"
                   if column.type.upper() in ("INTEGER", "FLOAT", "REAL") else column.name
                   for column in self.db["generations"].columns]
        return [dict(row) for row in self.db.query(
            f"select {', '.join(columns)} from generations where run_id = ? "
            "order by generation", [run_id])]

    def generation_score(self, run_id: int, generation: int) -> float | None:
        """The generation's logged score; None if missing or not a finite number."""
        rows = self.db.execute(
            f"select {finite('score')} from generations where run_id = ? and generation = ?",
            [run_id, generation]).fetchall()
        return None if not rows else rows[0][0]

    def run_columns(self, run_id: int, columns: tuple[str, ...] = ("score",)) -> np.ndarray:
        """float64[len(columns), generations] of the run's rows, generation order; NaN where a
        value is NULL or not a finite number."""
        if not set(columns) <= CURVE_COLUMNS:
            raise ValueError(f"unknown columns {set(columns) - CURVE_COLUMNS}")
        rows = self.db.execute(
            f"select {', '.join(finite(column) for column in columns)} from generations "
            "where run_id = ? order by generation", [run_id]).fetchall()
        if not rows:
            return np.zeros((len(columns), 0))
        return np.array(rows, dtype=float).T

    def evaluation_means(self) -> dict[int, float | None]:
        """run id -> mean return of its final evaluation; None where it is not a finite
        number (NULL, NaN, +-inf), so that no mean counts it."""
        return {row["run_id"]: row["mean_return"] for row in self.db.query(
            f"select run_id, {finite('mean_return')} as mean_return from evaluations")}

    def evaluation_row(self, run_id: int) -> dict[str, Any] | None:
        """The run's ``evaluations`` row (episodes, mean_return, sd_return), or None."""
        rows = [dict(row) for row in self.db.query(
            "select episodes, mean_return, sd_return from evaluations where run_id = ?",
            [run_id])]
        return rows[0] if rows else None

    def completed_groups(self) -> list[tuple[str, str]]:
        """The distinct (variant, sensing) pairs of completed runs."""
        return [(row["variant"], row["sensing"]) for row in self.db.query(
            "select distinct variant, sensing from runs where status = 'completed'")]

    def score_matrix(self, variant: str, sensing: str) -> np.ndarray:
        """float64[runs, generations] of the logged scores of the completed runs of
        (variant, sensing), NaN where missing."""
        runs = [row["id"] for row in self.db.query(
            "select id from runs where variant = ? and sensing = ? and status = 'completed' "
            "order by id", [variant, sensing])]
        return self.runs_score_matrix(runs)

    def runs_score_matrix(self, runs: list[int]) -> np.ndarray:
        """float64[runs, generations] of the logged scores of the given runs, in that order,
        NaN where missing."""
        if not runs:
            return np.zeros((0, 0))
        marks = ",".join("?" * len(runs))
        length = next(self.db.query(
            f"select max(generation) + 1 as n from generations where run_id in ({marks}) "
            f"and {GENERATION_OK}", runs))["n"] or 0
        matrix = np.full((len(runs), length), np.nan)
        for index, run_id in enumerate(runs):
            for row in self.db.query(
                    f"select generation, {finite('score')} as score from generations "
                    f"where run_id = ? and {GENERATION_OK}", [run_id]):
                if row["score"] is not None:
                    matrix[index, row["generation"]] = row["score"]
        return matrix
