"""How the report page words what it shows, for the number of runs behind it (issue 22).

A band and an interval are made over runs (docs/method.md §5.2): one run has neither. So the
page's headings, paragraphs and chart titles are worded for what is drawn:

- one run on the page: "the run's logged score", no band and no interval named;
- several arms, one run each: each arm's one run, and once that there is no band or interval;
- arms of several runs: the mean over runs and its 95 % t interval or band (the statistics
  module's words), and, when some arm has one run only, that such an arm has neither.

The counts are the runs per arm: a table row's ``runs``, or the runs an arm's mean curve is
drawn over (curves.ArmCurves.drawn). Pure text, no HTML.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

from bfc.coordinator.results.statistics import (
    BAND_TEXT,
    INTERVAL_NAME,
    INTERVAL_TEXT,
    OVERLAP_NAME,
)

ONE_RUN = "one run"  #: the page shows one run
ONE_PER_ARM = "one run per arm"  #: several arms, none with two runs
SOME_SINGLE = "some arms of one run"  #: arms of several runs, and some of one
SEVERAL = "several runs per arm"  #: every arm has two runs or more (or there is no run)


def runs_shown(counts: Iterable[int]) -> str:
    """Which of the four cases ``counts`` (runs per arm) is."""
    counts = [count for count in counts if count > 0]
    if not counts:
        return SEVERAL  # nothing to show yet: the words of the usual page
    if max(counts) == 1:
        return ONE_RUN if len(counts) == 1 else ONE_PER_ARM
    return SOME_SINGLE if min(counts) == 1 else SEVERAL


def has_intervals(counts: Iterable[int]) -> bool:
    """Whether some arm has two runs or more, so some interval or band is shown."""
    return runs_shown(counts) in (SOME_SINGLE, SEVERAL)


def runs_text(count: int) -> str:
    """``1 run``, ``2 runs``."""
    return f"{count} run" if count == 1 else f"{count} runs"


def seeds_text(seeds: Sequence[Any]) -> str:
    """``seed 0``, ``seeds 0, 1``."""
    return ("seed " if len(seeds) == 1 else "seeds ") + ", ".join(map(str, seeds))


# -- the converged-score table -------------------------------------------------------------------
def table_heading(rows: Sequence[dict[str, Any]]) -> str:
    """"Table 1: converged scores" only when a row is the paper's configuration; a page of
    one run says "Converged score of one run" (of the paper's configuration, if it is)."""
    paper = any(row.get("paper_configuration") for row in rows)
    case = runs_shown(row["runs"] for row in rows)
    if case == ONE_RUN:
        return ("Converged score of one run" +
                (" (the paper's Table 1 configuration)" if paper else ""))
    return "Table 1: converged scores" if paper else "Converged scores"


def table_header(name: str, rows: Sequence[dict[str, Any]]) -> str:
    """A column header: ``converged (± 95 % t)``, or ``converged`` when no row has an
    interval."""
    if has_intervals(row["runs"] for row in rows):
        return f"{name} (± {INTERVAL_NAME})"
    return name


def table_paragraph(rows: Sequence[dict[str, Any]]) -> str:
    """The paragraph above the table, saying what its numbers are."""
    case = runs_shown(row["runs"] for row in rows)
    overlap = (f"the overlap check compares our mean {OVERLAP_NAME}, used only for the "
               "overlap check, with the paper's interval")
    if case == ONE_RUN:
        return ("Converged score: the run's mean logged score over its last 250 generations. "
                "Final evaluation: the run's mean G over its final evaluation episodes. "
                "\"Paper\": the paper's figure, only for a run of the paper's configuration; "
                "the overlap check with it needs two runs or more.")
    if case == ONE_PER_ARM:
        return ("Converged score: each run's mean logged score over its last 250 generations, "
                "one run per arm. Final evaluation: each run's mean G over its final "
                "evaluation episodes. \"Paper\": the paper's figure, only for runs of the "
                "paper's configuration; the overlap check with it needs two runs or more.")
    text = ("Converged score: each run's mean logged score over its last 250 generations, "
            f"then the {INTERVAL_TEXT}. Final evaluation: each run's mean G over its final "
            "evaluation episodes, summarised over runs the same way. \"Paper\" and "
            f"\"overlap\": only for runs of the paper's configuration; {overlap}.")
    if case == SOME_SINGLE:
        text += " A row of one run has no interval and no overlap check."
    return text


# -- the learning curves -------------------------------------------------------------------------
def curves_heading(counts: Sequence[int]) -> str:
    return "Learning curve" if runs_shown(counts) == ONE_RUN else "Learning curves"


def curves_paragraph(counts: Sequence[int], window: int) -> str:
    """The paragraph above the learning curves (``window``: the moving average's length)."""
    smoothing = f"moving average over {window} generations"
    case = runs_shown(counts)
    if case == ONE_RUN:
        return f"The run's logged score, {smoothing}."
    if case == ONE_PER_ARM:
        return f"The logged score of each arm's one run, {smoothing}."
    text = (f"Mean over runs of the logged score, {smoothing}; the band is the "
            f"{INTERVAL_TEXT} at each generation.")
    if case == SOME_SINGLE:
        text += " An arm of one run is its run's score, with no band."
    return text


def curves_title(counts: Sequence[int], smoothed: str) -> str:
    """The learning-curve chart's title (``smoothed``: statistics.smoothing_text)."""
    case = runs_shown(counts)
    if case == ONE_RUN:
        return f"Learning curve: the run's logged score, {smoothed}"
    if case == ONE_PER_ARM:
        return f"Learning curves: each arm's one run, {smoothed}"
    return f"Learning curves: {BAND_TEXT}, {smoothed}"


def runs_chart_title(runs: int, smoothed: str) -> str:
    """The title of an arm's chart of its runs' own curves (in the arm's section, which names
    the arm: a long arm label would not fit a 640-unit chart's title)."""
    whose = "The run's" if runs == 1 else "Each run's"
    return f"{whose} logged score, {smoothed}"


# -- the sections --------------------------------------------------------------------------------
def variants_heading(counts: Sequence[int]) -> str:
    """The heading above the arms' sections."""
    if runs_shown(counts) == ONE_RUN:
        return "The run: its curve, critic F against G, critic error"
    if len(counts) == 1:
        return "The variant: its runs, seeds, per-run curves, critic F against G, critic error"
    return "Variants: runs, seeds, per-run curves, critic F against G, critic error"


def no_pairs_text(variants: Sequence[str]) -> str:
    """Why the paired comparisons are empty."""
    if len(set(variants)) < 2:
        return ("No pairs: this page has one variant; a pair is two variants run on the same "
                "seed.")
    return "No pairs: fewer than two variants with common seeds."
