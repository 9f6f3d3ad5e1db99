"""Interval estimates and paired tests for ``bfc-results`` (scipy.stats, not hand-written).

Two kinds of 95 % interval are used, and every output says which:
- ``1.96 SE`` (1.96 x sample SD / sqrt(n)): only where we compare with the paper, because
  that is how the paper's intervals were made; comparing like with like.
- ``t`` (t quantile with n - 1 degrees of freedom x SE): everywhere else. With n = 3 runs the
  multiplier is 4.30, not 1.96; the normal interval would claim far more than 3 runs show.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
from scipy import stats

from bfc.coordinator.results.values import is_number

Z95 = 1.96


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
    """(mean, 1.96 x SE): the paper's interval, for comparisons with the paper only."""
    mean, se = mean_and_se(values)
    return mean, None if se is None else Z95 * se


def t_multiplier(n: int) -> float:
    """The 97.5 % quantile of Student's t with n - 1 degrees of freedom (4.30 for n = 3)."""
    return float(stats.t.ppf(0.975, n - 1))


def t_interval(values: list[float]) -> tuple[float | None, float | None]:
    """(mean, t(0.975, n-1) x SE) of the finite values: a 95 % interval that is honest for
    small n."""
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
