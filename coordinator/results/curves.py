"""Learning curves for ``bfc-results curves``: per group of runs (the variant and the settings
that differ among the runs drawn: sensing, generations, parameters; grouping.py, which also
labels them, ``bidi_ens_td_lambda coupling=3``), the mean over runs of the logged score,
smoothed by a trailing moving average, with a 95 % t band over runs.

- A point is drawn only where its trailing window is full: the first generations' averages of
  1, 2, 3 ... episodes are noise (a spike at generation 0). A run shorter than 4 windows gets
  a window of a quarter of its length, and the axis label says which window was used.
- The band is clipped at 0: the team score G cannot be negative.
- Every line has its own colour and line style (11 colours, 4 styles), so neighbours in
  Table 1 order (stepwise_ens, stepwise) stay apart; the legend sits outside the axes.
- Optional paper marks: the paper's converged score ± its 1.96 SE at the final generation,
  for groups of the default parameters only.
- The file format follows the extension: .png, .pdf or .svg (vector).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bfc.coordinator.critics import VARIANTS
from bfc.coordinator.results.grouping import group_runs, has_default_parameters, selected_runs
from bfc.coordinator.results.stats import t_band
from bfc.coordinator.store.reads import ResultsReader

FORMATS = {".png": "png", ".pdf": "pdf", ".svg": "svg"}
#: tab10 and black: 11 distinguishable colours, one per Table 1 row
COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
           "#7f7f7f", "#bcbd22", "#17becf", "#000000"]
LINE_STYLES = ["-", "--", "-.", ":"]


@dataclass
class Curve:
    variant: str
    sensing: str
    label: str
    runs: int
    generations: np.ndarray  #: x of the points drawn (full windows only)
    mean: np.ndarray
    low: np.ndarray | None  #: band, clipped at 0; None for one run
    high: np.ndarray | None
    colour: str = ""
    style: str = "-"
    default_parameters: bool = True  #: the paper's parameters (paper marks only then)


def figure_format(out: Path) -> str:
    """The matplotlib format for ``out``'s extension; ValueError for another."""
    try:
        return FORMATS[out.suffix.lower()]
    except KeyError:
        raise ValueError(
            f"cannot tell the format of {out.name!r}: use .png, .pdf or .svg"
        ) from None


def _trailing_sums(values: np.ndarray, window: int) -> np.ndarray:
    cumulative = np.cumsum(values, axis=-1)
    shifted = np.zeros_like(cumulative)
    shifted[..., window:] = cumulative[..., :-window]
    return cumulative - shifted


def smooth(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average along the last axis (shorter windows at the start) of the
    finite values: NaN and +-inf (missing or unusable scores) are left out of each window's
    mean, and a window without a finite value is NaN (a gap in the curve)."""
    if values.shape[-1] == 0:
        return values
    finite = np.isfinite(values)
    if window <= 1:
        return np.where(finite, values, np.nan)
    sums = _trailing_sums(np.where(finite, values, 0.0), window)
    if finite.all():
        return sums / np.minimum(np.arange(1, values.shape[-1] + 1), window)
    counts = _trailing_sums(finite.astype(float), window)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)


def effective_window(window: int, length: int) -> int:
    """``window``, or a quarter of the run for runs shorter than 4 windows (at least 1)."""
    return window if length >= 4 * window else max(1, min(window, length // 4))


def curve_data(db: ResultsReader, window: int = 100, variants: list[str] | None = None,
               where: dict | None = None) -> tuple[list[Curve], int]:
    """The curves to draw (Table 1 order, styled) and the window used; ``where``: only runs
    of these settings (grouping.parse_where)."""
    runs = selected_runs(db, where, lambda run: run["status"] == "completed"
                         and (variants is None or run["variant"] in variants))
    groups = group_runs(runs)
    matrices = [(group, db.runs_score_matrix([run["run_id"] for run in group.runs]))
                for group in groups]
    matrices = [(group, matrix) for group, matrix in matrices if matrix.size]
    if not matrices:
        return [], window
    used = effective_window(window, min(matrix.shape[1] for _, matrix in matrices))
    curves = []
    for index, (group, matrix) in enumerate(matrices):
        smoothed = smooth(matrix, used)[:, used - 1:]
        mean = _mean_over_runs(smoothed)
        half = t_band(smoothed)
        curves.append(Curve(
            group.variant, group.settings["sensing"], f"{group.label}, n={matrix.shape[0]}",
            matrix.shape[0], np.arange(used - 1, matrix.shape[1]), mean,
            None if half is None else np.maximum(mean - half, 0.0),
            None if half is None else mean + half,
            COLOURS[index % len(COLOURS)], LINE_STYLES[index % len(LINE_STYLES)],
            has_default_parameters(group.settings),
        ))
    return curves, used


def _mean_over_runs(smoothed: np.ndarray) -> np.ndarray:
    """The mean over runs (rows) of the finite values of each point; NaN where none is."""
    if np.isfinite(smoothed).all():
        return smoothed.mean(axis=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # points where no run has a value
        return np.nanmean(smoothed, axis=0)


def plot_curves(
    db: ResultsReader, out: Path, window: int = 100, title: str | None = None,
    variants: list[str] | None = None, paper_marks: bool = False, where: dict | None = None,
) -> list[str]:
    """Write the figure to ``out`` (format from its extension); returns the labels drawn.
    Nothing is written when there is nothing to plot."""
    file_format = figure_format(out)
    curves, used = curve_data(db, window, variants, where)
    if not curves:
        return []
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(8.0, 4.2), dpi=150)
    for curve in curves:
        axes.plot(curve.generations, curve.mean, label=curve.label, color=curve.colour,
                  linestyle=curve.style, linewidth=1.3)
        if curve.low is not None:
            axes.fill_between(curve.generations, curve.low, curve.high, color=curve.colour,
                              alpha=0.12, linewidth=0)
        spec = VARIANTS.get(curve.variant)
        if (paper_marks and curve.default_parameters and spec is not None
                and spec.paper_score is not None):
            mean, half = spec.paper_score
            axes.errorbar([curve.generations[-1]], [mean], yerr=[half], color=curve.colour,
                          marker="D", markersize=4, capsize=3, linewidth=1)
    axes.set_xlabel("generation")
    axes.set_ylabel(f"logged score G\n(moving average of {used} generations)", fontsize=9)
    subtitle = "mean over runs, 95 % t band"
    if paper_marks:
        subtitle += "; ◆ paper's score ± 1.96 SE (6000 generations)"
    axes.set_title(title or f"Learning curves: {subtitle}", fontsize=10)
    axes.set_ylim(bottom=0)
    axes.grid(alpha=0.3)
    axes.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False,
                handlelength=3.0)
    figure.tight_layout()
    figure.savefig(out, format=file_format, bbox_inches="tight")
    plt.close(figure)
    return [curve.label for curve in curves]
