"""Learning curves for ``bfc-results curves``: mean logged score over runs, smoothed, with a
95 % band (1.96 x SE over runs), one line per variant (and sensing mode)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bfc.coordinator.critics import table_rank
from bfc.coordinator.store.queries import ResultsReader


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
    db: ResultsReader, out: Path, window: int = 100, title: str | None = None
) -> list[str]:
    """Write the figure to ``out`` (PNG); returns the labels drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pairs = db.completed_groups()
    pairs.sort(key=lambda pair: (table_rank(pair[0]), pair))
    several_modes = len({sensing for _, sensing in pairs}) > 1
    figure, axes = plt.subplots(figsize=(11, 6.5), dpi=120)
    colours = plt.get_cmap("tab20")
    labels = []
    for index, (variant, sensing) in enumerate(pairs):
        matrix = smooth(db.score_matrix(variant, sensing), window)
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
