"""Learning curves for ``bfc-results curves``, and the data the report's charts draw: per arm
(the variant and the settings that differ among the runs drawn: sensing, generations,
parameters; grouping.py, which also labels them, ``bidi_ens_td_lambda coupling=3``), the mean
over runs of the logged score, smoothed, with a 95 % t band over runs. The window, the first
drawn generation, the band, its clipping and partial data follow docs/method.md §5.2
(statistics.py computes them); :func:`arm_curves` is the one computation both use.

- Every arm has the colour and dashing of colours.py (twelve distinct colours, the same on
  the report page); the legend sits outside the axes, beside them, or below them when an
  arm label is long (a grid study's `bidi_ens_td_lambda population=30 reinserted=22`).
- Optional paper marks: the paper's converged score ± its 1.96 SE at the final generation,
  for groups of the default parameters only.
- The file format follows the extension: .png, .pdf or .svg (vector).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bfc.coordinator.critics import VARIANTS
from bfc.coordinator.results.colours import style_of
from bfc.coordinator.results.grouping import (
    RunGroup,
    group_runs,
    has_default_parameters,
    selected_runs,
)
from bfc.coordinator.results.statistics import (
    BAND_TEXT,
    OVERLAP_NAME,
    SQUARED_ERROR_RANGE,
    UNBOUNDED,
    CurvePoints,
    curve_over_runs,
    effective_window,
    is_finished,
    run_curve,
    score_range,
    smoothing_text,
)
from bfc.coordinator.store.reads import ResultsReader

FORMATS = {".png": "png", ".pdf": "pdf", ".svg": "svg"}
#: labels longer than this go in a legend below the axes, which keep the figure's width
LEGEND_BESIDE = 32


@dataclass
class Curve:
    variant: str
    sensing: str
    label: str
    runs: int
    generations: np.ndarray  #: x of the points drawn (docs/method.md §5.2)
    mean: np.ndarray
    low: np.ndarray | None  #: band, clipped to G's range; None for one run
    high: np.ndarray | None
    colour: str = ""
    style: str = "-"
    default_parameters: bool = True  #: the paper's parameters (paper marks only then)
    key: str = ""  #: the arm's label (grouping.py), without the run count
    runs_finished: int = 0
    runs_per_point: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))

    def as_json(self) -> dict:
        """The curve as the report's ``"curves"`` entries: JSON-ready lists."""
        points = CurvePoints(self.generations, self.mean, self.low, self.high,
                             self.runs_per_point)
        return {"key": self.key, "label": self.label, "variant": self.variant,
                "runs": self.runs, "runs_finished": self.runs_finished, **points.as_json()}


def figure_format(out: Path) -> str:
    """The matplotlib format for ``out``'s extension; ValueError for another."""
    try:
        return FORMATS[out.suffix.lower()]
    except KeyError:
        raise ValueError(
            f"cannot tell the format of {out.name!r}: use .png, .pdf or .svg"
        ) from None


@dataclass
class ArmCurves:
    """One arm's curves, as every output draws them (docs/method.md §5.2)."""

    group: RunGroup
    finished: int  #: runs of the arm that are completed
    score: CurvePoints  #: the mean over runs of the logged score G, band clipped to G's range
    run_scores: list[CurvePoints]  #: each run's own smoothed G, to its own last generation
    logged: bool  #: some run of the arm has a logged generation
    critic_f: CurvePoints | None = None  #: the critic's F (no bound), with ``critics``
    critic_error: CurvePoints | None = None  #: (F - G)^2, band clipped at 0
    has_critic: bool = False  #: some run has a finite critic F
    drawn: int = 0  #: the runs the mean curves are over (:func:`drawn_runs`)

    @property
    def runs(self) -> int:
        return len(self.group.runs)


def _planned_length(group: RunGroup, rows: list[np.ndarray]) -> int:
    """The arm's planned generations (its longest logged run where none is stored)."""
    return group.settings.get("generations") or max((len(row) for row in rows), default=0)


def arm_curves(db: ResultsReader, runs: list[dict], window: int, critics: bool = False
               ) -> tuple[list[ArmCurves], int]:
    """The curves of ``runs`` (run summaries with settings, grouping.selected_runs), one
    :class:`ArmCurves` per arm (grouping.group_runs), and the window used: ``window``, shrunk
    for the shortest arm drawn (statistics.effective_window). ``critics``: also F and
    (F - G)^2. The one computation behind ``bfc-results curves`` and the report's charts."""
    columns = ("score", "critic_f", "critic_error") if critics else ("score",)
    read = [(group, [db.run_columns(run["run_id"], columns) for run in group.runs])
            for group in group_runs(runs)]
    lengths = [_planned_length(group, [values[0] for values in per_run])
               for group, per_run in read if any(values.shape[1] for values in per_run)]
    used = effective_window(window, min(lengths)) if lengths else window
    arms = []
    for group, per_run in read:
        scores = [values[0] for values in per_run]
        drawn = drawn_runs(group.runs, scores)
        arm = ArmCurves(group, sum(is_finished(run) for run in group.runs),
                        curve_over_runs([scores[i] for i in drawn], used,
                                        score_range(group.settings)),
                        [run_curve(row, used) for row in scores],
                        any(len(row) for row in scores), drawn=len(drawn))
        if critics:
            arm.critic_f = curve_over_runs([per_run[i][1] for i in drawn], used, UNBOUNDED)
            arm.critic_error = curve_over_runs([per_run[i][2] for i in drawn], used,
                                               SQUARED_ERROR_RANGE)
            arm.has_critic = any(bool(np.isfinite(values[1]).any()) for values in per_run)
        arms.append(arm)
    return arms, used


def drawn_runs(runs: list[dict], scores: list[np.ndarray]) -> list[int]:
    """The indices of the runs an arm's mean curve is drawn over (docs/method.md §5.2): its
    finished runs if it has any, else its running runs with a logged generation. So a curve
    never mixes a finished run with a running one."""
    finished = [index for index, run in enumerate(runs) if is_finished(run)]
    return finished or [index for index, row in enumerate(scores) if len(row)]


def legend_label(arm: ArmCurves) -> str:
    """``stepwise, n=2``; while some run is not finished, which runs the curve is over:
    ``stepwise, n=1 finished (1 running, not drawn)`` or ``stepwise, n=2 running``."""
    label = arm.group.label
    if arm.finished == arm.runs:
        return f"{label}, n={arm.runs}"
    if arm.finished:
        return (f"{label}, n={arm.finished} finished ({arm.runs - arm.finished} running, "
                "not drawn)")
    return f"{label}, n={arm.drawn} running"


def curves_of(arms: list[ArmCurves]) -> list[Curve]:
    """The learning curves of the arms with a logged generation, Table 1 order, each in the
    colour and dashing of its arm's place among ``arms`` (colours.py: the page's too)."""
    curves = []
    for index, arm in enumerate(arms):
        if not arm.logged:
            continue
        group = arm.group
        colour, dashed = style_of(index)
        curves.append(Curve(
            group.variant, group.settings["sensing"], legend_label(arm), arm.runs,
            arm.score.generations, arm.score.mean, arm.score.low, arm.score.high,
            colour, "--" if dashed else "-",
            has_default_parameters(group.settings), group.label, arm.finished,
            arm.score.runs_per_point,
        ))
    return curves


def curve_data(db: ResultsReader, window: int = 100, variants: list[str] | None = None,
               where: dict | None = None) -> tuple[list[Curve], int]:
    """The curves of the completed runs to draw (Table 1 order, styled) and the window used;
    ``where``: only runs of these settings (grouping.parse_where)."""
    runs = selected_runs(db, where, lambda run: run["status"] == "completed"
                         and (variants is None or run["variant"] in variants))
    arms, used = arm_curves(db, runs, window)
    return curves_of(arms), used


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
                and spec.paper_score is not None and len(curve.generations)):
            mean, half = spec.paper_score
            axes.errorbar([curve.generations[-1]], [mean], yerr=[half], color=curve.colour,
                          marker="D", markersize=4, capsize=3, linewidth=1)
    axes.set_xlabel("generation")
    axes.set_ylabel(f"logged score G\n({smoothing_text(used)})", fontsize=9)
    # one run per curve: no mean over runs and no band to name
    subtitle = BAND_TEXT if any(curve.low is not None for curve in curves) else (
        "each curve one run's logged score" if all(curve.runs == 1 for curve in curves)
        else "mean over runs")
    if paper_marks:
        subtitle += f"; ◆ paper's score {OVERLAP_NAME} (6000 generations)"
    axes.set_title(title or f"Learning curves: {subtitle}", fontsize=10)
    axes.set_ylim(bottom=0)
    axes.grid(alpha=0.3)
    if max(len(curve.label) for curve in curves) > LEGEND_BESIDE:  # long arm labels: below
        axes.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), fontsize=8,
                    frameon=False, handlelength=3.0, ncol=1 if len(curves) <= 4 else 2)
    else:
        axes.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False,
                    handlelength=3.0)
    figure.tight_layout()
    figure.savefig(out, format=file_format, bbox_inches="tight")
    plt.close(figure)
    return [curve.label for curve in curves]
