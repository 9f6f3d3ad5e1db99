"""Learning curves for ``bfc-results curves``: mean logged score over runs, smoothed, with a
95 % band (1.96 x SE over runs), one line per variant (and sensing mode)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import sqlite_utils

from coordinator.critics.base import TABLE_ORDER


def score_matrix(db: sqlite_utils.Database, variant: str, sensing: str) -> np.ndarray:
    """float64[runs, generations] of logged scores of the completed runs (NaN where missing)."""
    runs = [
        row["id"]
        for row in db.query(
            "select id from runs where variant = ? and sensing = ? and status = 'completed' "
            "order by id",
            [variant, sensing],
        )
    ]
    if not runs:
        return np.zeros((0, 0))
    length = (
        max(
            row["n"]
            for row in db.query(
                "select max(generation) + 1 as n from generations where run_id in ({})".format(
                    ",".join("?" * len(runs))
                ),
                runs,
            )
        )
        or 0
    )
    matrix = np.full((len(runs), length), np.nan)
    for index, run_id in enumerate(runs):
        for row in db.query("select generation, score from generations where run_id = ?", [run_id]):
            matrix[index, row["generation"]] = row["score"]
    return matrix


def smooth(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average along the last axis (shorter windows at the start)."""
    if window <= 1 or values.shape[-1] == 0:
        return values
    filled = np.nan_to_num(values)
    cumulative = np.cumsum(filled, axis=-1)
    shifted = np.zeros_like(cumulative)
    shifted[..., window:] = cumulative[..., :-window]
    counts = np.minimum(np.arange(1, values.shape[-1] + 1), window)
    return (cumulative - shifted) / counts


def plot_curves(
    db: sqlite_utils.Database, out: Path, window: int = 100, title: str | None = None
) -> list[str]:
    """Write the figure to ``out`` (PNG); returns the labels drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pairs = [
        (row["variant"], row["sensing"])
        for row in db.query("select distinct variant, sensing from runs where status = 'completed'")
    ]
    order = {name: index for index, name in enumerate(TABLE_ORDER)}
    pairs.sort(key=lambda pair: (order.get(pair[0], len(order)), pair))
    several_modes = len({sensing for _, sensing in pairs}) > 1
    figure, axes = plt.subplots(figsize=(11, 6.5), dpi=120)
    colours = plt.get_cmap("tab20")
    labels = []
    for index, (variant, sensing) in enumerate(pairs):
        matrix = smooth(score_matrix(db, variant, sensing), window)
        if matrix.size == 0:
            continue
        mean = matrix.mean(axis=0)
        runs = matrix.shape[0]
        half = 1.96 * matrix.std(axis=0, ddof=1) / np.sqrt(runs) if runs > 1 else None
        label = f"{variant} ({sensing})" if several_modes else variant
        label += f", n={runs}"
        generations = np.arange(matrix.shape[1])
        colour = colours(index % 20)
        axes.plot(generations, mean, label=label, color=colour, linewidth=1.4)
        if half is not None:
            axes.fill_between(
                generations, mean - half, mean + half, color=colour, alpha=0.15, linewidth=0
            )
        labels.append(label)
    axes.set_xlabel("generation")
    axes.set_ylabel(f"logged score G (moving average of {window} generations)")
    axes.set_title(title or "Learning curves: mean over runs, 95 % band (1.96 x SE)")
    axes.grid(alpha=0.3)
    if labels:
        axes.legend(loc="upper left", fontsize=8, ncol=2 if len(labels) > 8 else 1)
    figure.tight_layout()
    figure.savefig(out, format="png")
    plt.close(figure)
    return labels
