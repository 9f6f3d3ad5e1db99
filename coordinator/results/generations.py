"""``bfc-results generations``: one run's rows, thinned (--every, --last), in four formats."""

from __future__ import annotations

import csv
import io
from typing import Any

from rich.console import Console
from rich.table import Table

from bfc.coordinator.results.values import json_text

#: the generations table's columns after the run id, in schema order
COLUMNS = ("generation", "score", "trace_lambda", "mean_fitness", "best_fitness",
           "mean_return", "best_return", "critic_f", "critic_error", "train_seconds")


def select_rows(rows: list[dict[str, Any]], every: int = 1, last: int | None = None
                ) -> list[dict[str, Any]]:
    """The last ``last`` rows (if given), then every ``every``-th of them, always keeping the
    final one (the run's end is what one looks for)."""
    if last is not None:
        rows = rows[-last:]
    if every > 1 and rows:
        kept = rows[::every]
        if kept[-1] is not rows[-1]:
            kept.append(rows[-1])
        rows = kept
    return rows


def _cell(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def print_rows(rows: list[dict[str, Any]], run_id: int, how: str, console: Console) -> None:
    """``how``: table (rich), json, or csv; every column of the generations table."""
    columns = [column for column in COLUMNS if column in rows[0]]
    columns += [column for column in rows[0] if column not in columns and column != "run_id"]
    if how == "json":
        print(json_text(rows))
    elif how == "csv":
        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, fieldnames=["run_id", *columns], lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
        print(buffer.getvalue(), end="")
    else:
        table = Table(title=f"run {run_id}: {len(rows)} rows")
        for column in columns:
            table.add_column(column, justify="right")
        for row in rows:
            table.add_row(*(_cell(row[column]) for column in columns))
        console.print(table)
