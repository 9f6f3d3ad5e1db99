"""The one statistics module of ``bfc-results``: the table (terminal, Markdown, JSON), the
curves (PNG, SVG, PDF), compare, the report and the live page take their intervals, bands,
smoothing, partial-data rule and the words that name them from here, so the same data gives
the same numbers in every output. The rules are stated once, in docs/method.md §5.2; the
functions below implement them (scipy.stats for the quantiles and tests, not hand-written).

- A mean over runs gets a 95 % t interval, t(0.975, n - 1) x SE (:func:`t_interval`); with
  n = 3 runs the multiplier is 4.30, not 1.96.
- The paper's 1.96 SE (:func:`z_interval`) is used only to check overlap with the paper's
  figure, because that is how the paper's intervals were made.
- Learning curves: :func:`smooth`, :func:`effective_window` and :func:`curve_over_runs`
  (drawn where the window is full and every run has arrived, band clipped to the metric's
  range: :func:`score_range`, :data:`SQUARED_ERROR_RANGE`, :data:`UNBOUNDED`).
- Partial data: :func:`converged_score` (none before 250 logged generations of a running run)
  and :func:`finished_note`.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import stats

from bfc.common.constants import CONVERGED_WINDOW
from bfc.common.parameters import DEFAULT_PARAMETERS
from bfc.coordinator.results.values import is_number

Z95 = 1.96

# -- the words every output shows for these (docs/method.md §5.2) ------------------------------
#: the interval of a mean over runs, as a column header says it: "converged (± 95 % t)"
INTERVAL_NAME = "95 % t"
#: the same, in a sentence
INTERVAL_TEXT = "mean over runs ± 95 % t interval"
#: the interval of the overlap-with-the-paper check, and only of it
OVERLAP_NAME = "± 1.96 SE, the paper's interval"
#: a learning curve's line and band
BAND_TEXT = "mean over runs, 95 % t band"


def smoothing_text(window: int) -> str:
    """How a curve is smoothed, for an axis or a title: ``moving average of 75 generations``."""
    return f"moving average of {window} generations"


def finished_note(runs: int, finished: int) -> str:
    """``1 of 2 finished`` when some of ``runs`` are not finished, else ""."""
    return "" if finished >= runs else f"{finished} of {runs} finished"


# -- intervals over runs -------------------------------------------------------------------------
def finite_values(values) -> list[float]:
    """The finite numbers of ``values``: None, NaN and +-inf are left out of every mean."""
    return [float(value) for value in values if is_number(value)]


def mean_and_se(values: list[float]) -> tuple[float | None, float | None]:
    """(mean, sample SD / sqrt(n)) of the finite values; the SE is None for fewer than 2
    values, either is None where it overflows a double."""
    values = finite_values(values)
    if not values:
        return None, None
    n = len(values)
    try:
        mean = math.fsum(values) / n
    except OverflowError:  # a sum past the largest double: divide first
        mean = math.fsum(value / n for value in values)
    if n < 2:
        return mean, None
    try:
        variance = math.fsum((value - mean) ** 2 for value in values) / (n - 1)
    except OverflowError:  # values near the largest double
        return mean, None
    return mean, math.sqrt(variance) / math.sqrt(n)


def z_interval(values: list[float]) -> tuple[float | None, float | None]:
    """(mean, 1.96 x SE): the paper's interval, for the overlap with the paper only."""
    mean, se = mean_and_se(values)
    return mean, None if se is None else Z95 * se


def t_multiplier(n: int) -> float:
    """The 97.5 % quantile of Student's t with n - 1 degrees of freedom (4.30 for n = 3)."""
    return float(stats.t.ppf(0.975, n - 1))


def t_interval(values: list[float]) -> tuple[float | None, float | None]:
    """(mean, t(0.975, n-1) x SE) of the finite values: the 95 % interval of a mean over
    runs, honest for small n."""
    values = finite_values(values)
    mean, se = mean_and_se(values)
    return mean, None if se is None else t_multiplier(len(values)) * se


def t_band(matrix: np.ndarray) -> np.ndarray | None:
    """Per column of ``matrix`` (runs x points): the t half-width over the runs with a finite
    value there (NaN where fewer than 2 have); None for 1 run."""
    runs = matrix.shape[0]
    if runs < 2:
        return None
    finite = np.isfinite(matrix)
    counts = finite.sum(axis=0)
    if counts.min(initial=runs) == runs:  # every value finite: the plain formula
        return t_multiplier(runs) * matrix.std(axis=0, ddof=1) / np.sqrt(runs)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # columns of fewer than 2 values
        spread = np.nanstd(np.where(finite, matrix, np.nan), axis=0, ddof=1)
        multiplier = stats.t.ppf(0.975, np.maximum(counts, 2) - 1)
        half = multiplier * spread / np.sqrt(np.maximum(counts, 1))
    return np.where(counts >= 2, half, np.nan)


def mean_over_runs(matrix: np.ndarray) -> np.ndarray:
    """The mean over runs (rows) of the finite values of each point; NaN where none is."""
    if np.isfinite(matrix).all():
        return matrix.mean(axis=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # points where no run has a value
        return np.nanmean(np.where(np.isfinite(matrix), matrix, np.nan), axis=0)


def paired_tests(differences: list[float]) -> dict[str, float | None]:
    """Two-sided p-values that the paired differences centre on 0: the paired t test and the
    Wilcoxon signed-rank test (exact for small n); None where a test is undefined (fewer than
    2 pairs, or every difference 0)."""
    result: dict[str, float | None] = {"t_p": None, "wilcoxon_p": None}
    values = np.asarray(finite_values(differences), dtype=float)
    if len(values) < 2 or not np.any(values != 0):
        return result
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # scipy warns about small samples; n is reported
        if np.std(values, ddof=1) > 0:
            result["t_p"] = float(stats.ttest_1samp(values, 0.0).pvalue)
        result["wilcoxon_p"] = float(stats.wilcoxon(values).pvalue)
    return {key: (None if value is None or math.isnan(value) else value)
            for key, value in result.items()}


def format_p(p: float | None) -> str:
    if p is None:
        return "-"
    return "< 0.001" if p < 0.001 else f"{p:.3f}"


# -- partial data ----------------------------------------------------------------------------------
def is_finished(run: dict[str, Any]) -> bool:
    return run["status"] == "completed"


def has_converged_window(run: dict[str, Any]) -> bool:
    """A run summary that can have a converged score: completed, or with at least 250 logged
    generations (docs/method.md §5.2)."""
    return is_finished(run) or (run["generations"] or 0) >= CONVERGED_WINDOW


def converged_score(run: dict[str, Any]) -> float | None:
    """A run summary's converged score (store/reads: the mean of its last 250 logged
    scores), or None while it has none yet (:func:`has_converged_window`)."""
    return run["converged_score"] if has_converged_window(run) else None


# -- the metrics' possible ranges (docs/method.md §1, §4) ----------------------------------------
Range = tuple[float, float]
#: the critic's F: an estimate with no bound
UNBOUNDED: Range = (-math.inf, math.inf)
#: the squared critic error (F - G)^2
SQUARED_ERROR_RANGE: Range = (0.0, math.inf)


def score_range(settings: dict[str, Any] | None = None) -> Range:
    """The logged score G's range: 0 to pois x steps (a step adds 1 per captured POI slot, and
    a slot is captured at most once a step, docs/method.md §1.4). ``settings``: a run's flat
    settings (grouping.settings_of); the default parameters without them."""
    domain = DEFAULT_PARAMETERS.domain
    settings = settings or {}
    pois = settings.get("domain.pois", domain.pois)
    steps = settings.get("domain.steps", domain.steps)
    return 0.0, float(pois * steps)


# -- smoothing and curves (docs/method.md §5.2) --------------------------------------------------
def _trailing_sums(values: np.ndarray, window: int) -> np.ndarray:
    cumulative = np.cumsum(values, axis=-1)
    shifted = np.zeros_like(cumulative)
    shifted[..., window:] = cumulative[..., :-window]
    return cumulative - shifted


def smooth(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average along the last axis (shorter windows at the start, which
    :func:`curve_over_runs` does not draw) of the finite values: NaN and +-inf (missing or
    unusable scores) are left out of each window's mean, and a window without a finite value
    is NaN (a gap in the curve)."""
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
    """``window``, or a quarter of ``length`` for runs shorter than 4 windows (at least 1);
    ``length``: the planned generations of the shortest runs drawn together."""
    return window if length >= 4 * window else max(1, min(window, length // 4))


@dataclass
class CurvePoints:
    """The points of one curve: generation g's value is the mean of generations
    g - window + 1 .. g (first drawn: g = window - 1)."""

    generations: np.ndarray  #: int, the x of each point
    mean: np.ndarray
    low: np.ndarray | None  #: the band, clipped to the metric's range; None for one run
    high: np.ndarray | None
    runs_per_point: np.ndarray  #: int, the runs with a finite value at each point

    def as_json(self) -> dict[str, list]:
        """JSON-ready lists (None where a value is missing)."""
        def floats(values: np.ndarray | None) -> list[float | None]:
            if values is None:
                return [None] * len(self.generations)
            return [float(value) if math.isfinite(value) else None for value in values]

        return {"generations": [int(g) for g in self.generations], "mean": floats(self.mean),
                "low": floats(self.low), "high": floats(self.high),
                "runs_per_point": [int(count) for count in self.runs_per_point]}


def stack(rows: list[np.ndarray], length: int) -> np.ndarray:
    """runs x ``length``: each row's first ``length`` values, NaN-padded."""
    matrix = np.full((len(rows), length), np.nan)
    for index, row in enumerate(rows):
        matrix[index, :min(len(row), length)] = row[:length]
    return matrix


def curve_over_runs(rows: list[np.ndarray], window: int, bounds: Range = UNBOUNDED
                    ) -> CurvePoints:
    """The mean over runs of each run's smoothed ``rows`` (its values in generation order),
    drawn from generation ``window - 1`` to the last generation every run has reached, with
    the 95 % t band over the runs with a value at each point, clipped to ``bounds``."""
    reached = min((len(row) for row in rows), default=0)
    smoothed = smooth(stack(rows, reached), window)[:, window - 1:]
    generations = np.arange(window - 1, max(reached, window - 1))
    counts = np.isfinite(smoothed).sum(axis=0).astype(int)
    if not rows or smoothed.shape[1] == 0:
        return CurvePoints(generations, np.zeros(0), None, None, counts)
    mean = mean_over_runs(smoothed)
    half = t_band(smoothed)
    if half is None:
        return CurvePoints(generations, mean, None, None, counts)
    low, high = bounds
    with np.errstate(invalid="ignore"):
        return CurvePoints(generations, mean, np.clip(mean - half, low, high),
                           np.clip(mean + half, low, high), counts)


def run_curve(row: np.ndarray, window: int) -> CurvePoints:
    """One run's smoothed values, from generation ``window - 1`` to its last (no band)."""
    return curve_over_runs([row], window)
