"""One truth: the same database gives the same numbers in every output (issue 21).

The terminal table, ``--markdown`` and ``--json`` of ``bfc-results table`` (typer's CliRunner
on the app the console script calls), the report page's table cells (report_html.render of
report.gather), and the data behind the figures (curves.curve_data against gather's
``"curves"``), on real SQLite files: one with a finished and an unfinished run of one arm, one
with arms of two generation counts. The rules are docs/method.md §5.2 (statistics.py).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from bfc.coordinator.results import report, report_html
from bfc.coordinator.results.curves import arm_curves, curve_data
from bfc.coordinator.results.grouping import selected_runs
from bfc.coordinator.results.statistics import (
    curve_over_runs,
    effective_window,
    score_range,
    t_multiplier,
)
from bfc.coordinator.results.table import format_interval
from bfc.coordinator.run_records import EvaluationRecord, GenerationRecord, RunConfig
from bfc.coordinator.store.reads import open_read_only
from bfc.coordinator.store.results_store import ResultsStore, open_database
from tests.results.test_table_and_curves import results

T2 = 12.706204736174698  #: t(0.975, 1): the 95 % t multiplier for 2 runs


def _steps(generation: int) -> float:
    return 1.0 if generation < 50 else 2.0


def _four(generation: int) -> float:
    return 4.0


#: (variant, seed, planned generations, logged generations, score of g, completed)
Run = tuple[str, int, int, int, Callable[[int], float], bool]
#: stepwise seed 0 finished (converged 2.0), seed 1 running at 260 of 300 (converged 4.0 so far);
#: no_critic seed 0 running at generation 1 (no converged score yet)
PARTIAL: list[Run] = [("stepwise", 0, 300, 300, _steps, True),
                      ("stepwise", 1, 300, 260, _four, False),
                      ("no_critic", 0, 300, 1, _four, False)]
#: stepwise of 300 and of 600 generations, two seeds each, all finished
LENGTHS: list[Run] = [("stepwise", 0, 300, 300, _steps, True),
                      ("stepwise", 1, 300, 300, _four, True),
                      ("stepwise", 0, 600, 600, _four, True),
                      ("stepwise", 1, 600, 600, _steps, True)]


def make_database(path: Path, runs: list[Run]) -> Path:
    """The runs, with a critic F and its squared error (seed 0: 0.01, seed 1: 4.0), and a final
    evaluation of score + 0.5 for the completed ones."""
    db = open_database(path)
    store = ResultsStore(db, "etruth")
    store.create_experiment("test", "0", "host")
    ids = store.create_runs(((RunConfig(v, s, 0, planned), "published")
                             for v, s, planned, _, _, _ in runs), "0")
    for run_id, (_, seed, _, logged, score, completed) in zip(ids, runs, strict=True):
        error = 0.01 if seed == 0 else 4.0
        for generation in range(logged):
            value = score(generation)
            store.add_generation(run_id, GenerationRecord(
                generation, value, None, 0.0, 0.0, 0.0, 0.0, value + math.sqrt(error), error,
                0.0), generation + 1)
        if completed:
            store.add_evaluation(run_id, EvaluationRecord(100, score(logged - 1) + 0.5, 1.0))
            store.set_status(run_id, "completed")
    store.flush()
    db.close()
    return path


@pytest.fixture(scope="module")
def partial(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_database(tmp_path_factory.mktemp("truth") / "partial.db", PARTIAL)


@pytest.fixture(scope="module")
def lengths(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_database(tmp_path_factory.mktemp("truth") / "lengths.db", LENGTHS)


# -- the table's cells in each output -------------------------------------------------------------
def _terminal_cells(text: str) -> list[list[str]]:
    """The body rows of the terminal table (table_terminal.py: columns apart by 2 or more
    spaces, no rules), below its header line (the one starting with "variant")."""
    lines = text.splitlines()
    start = next(index for index, line in enumerate(lines) if line.startswith("variant"))
    return [re.split(r"\s{2,}", line.strip()) for line in lines[start + 2:]
            if line.strip() and not line.startswith(("─", "not in the paper", "variant"))]


def _markdown_cells(text: str) -> list[list[str]]:
    return [[cell.strip().strip("`") for cell in line.strip().strip("|").split("|")]
            for line in text.splitlines() if line.startswith("| `")]


def _page_cells(html: str) -> list[list[str]]:
    rows = re.findall(r"<tr data-variant=[^>]*>(.*?)</tr>", html)
    return [[re.sub(r"<[^>]+>", "", cell) for cell in re.findall(r"<td[^>]*>(.*?)</td>", row)]
            for row in rows]


def _every_output(path: Path, *options: str) -> list[dict]:
    """The table rows of --json; asserts the terminal, Markdown and page cells say the same."""
    rows = json.loads(results("table", "--db", str(path), "--json", *options, check=True).stdout)
    expected = [(row["label"], str(row["generations"]), str(row["runs"]),
                 format_interval(row["converged_mean"], row["converged_ci95"]),
                 format_interval(row["evaluation_mean"], row["evaluation_ci95"]))
                for row in rows]
    shown = results("table", "--db", str(path), *options, check=True).stdout
    terminal = _terminal_cells(shown)
    # variant, paper row, [sensing, generations where they differ], runs, converged, evaluation
    assert [(c[0], c[-3], c[-2], c[-1]) for c in terminal] == [
        (label, runs, converged, evaluation) for label, _, runs, converged, evaluation in expected]
    for generations in {row[1] for row in expected}:  # a column, or the title when constant
        assert (len({row[1] for row in expected}) > 1
                or f"{generations} generations" in " ".join(shown.split()))
    markdown = _markdown_cells(results("table", "--db", str(path), "--markdown", *options,
                                       check=True).stdout)
    assert [(c[0], c[3], c[4], c[5], c[6]) for c in markdown] == expected
    page = report.gather(open_read_only(path), include_unfinished="--include-unfinished"
                         in options, replays=False)
    # the page's table has the Markdown's columns
    cells = _page_cells(report_html.render(page))
    assert [(c[0], c[3], c[4], c[5], c[6]) for c in cells] == expected
    assert json.loads(json.dumps(page["table"])) == rows  # the page's rows are the JSON's
    return rows


def test_a_row_with_an_unfinished_run_says_so_in_every_output(partial: Path) -> None:
    rows = _every_output(partial, "--include-unfinished")
    stepwise, no_critic = rows
    # seed 0: last 250 of 300 are 2.0; seed 1 (running, 260 logged): 4.0; mean 3, SD sqrt(2)
    assert stepwise["label"] == "stepwise (1 of 2 finished)" and stepwise["arm"] == "stepwise"
    assert (stepwise["runs"], stepwise["runs_finished"], stepwise["converged_runs"]) == (2, 1, 2)
    assert stepwise["converged_mean"] == 3.0
    assert math.isclose(stepwise["converged_ci95"], T2, rel_tol=1e-12)
    assert math.isclose(stepwise["converged_se196"], 1.96, rel_tol=1e-12)
    # a run at generation 1 has no converged score yet: "-", not 0.00 ± 0.00
    assert no_critic["label"] == "no_critic (0 of 1 finished)"
    assert no_critic["converged_mean"] is None and no_critic["converged_ci95"] is None
    assert no_critic["runs_not_converged_yet"] == 1 and no_critic["runs_without_finite_score"] == 0
    shown = results("table", "--db", str(partial), "--include-unfinished", check=True)
    assert "3.00 ± 12.71" in shown.stdout and "0.00 ± 0.00" not in shown.stdout
    assert "no converged score yet" in shown.stderr
    # without --include-unfinished: the finished run alone, and no note
    [alone] = _every_output(partial)
    assert (alone["label"], alone["runs"], alone["runs_finished"]) == ("stepwise", 1, 1)
    assert alone["converged_mean"] == 2.0


def test_arms_of_two_generation_counts_agree_in_every_output(lengths: Path) -> None:
    rows = _every_output(lengths)
    assert [(row["label"], row["generations"]) for row in rows] == [("stepwise", 300),
                                                                    ("stepwise", 600)]
    for row in rows:  # one seed converges to 2, the other to 4, in both arms
        assert row["converged_mean"] == 3.0
        assert math.isclose(row["converged_ci95"], T2, rel_tol=1e-12)


# -- the data behind the figures ------------------------------------------------------------------
@pytest.mark.parametrize("name", ["partial", "lengths"])
def test_the_page_draws_the_numbers_of_the_curves_figure(name: str, request) -> None:
    reader = open_read_only(request.getfixturevalue(name))
    for window in (100, 10):
        curves, used = curve_data(reader, window)
        page = report.gather(reader, window, replays=False)
        assert page["window_used"] == used
        assert page["curves"] == [curve.as_json() for curve in curves]
        assert json.dumps(page["curves"], allow_nan=False)  # JSON-ready: no NaN, no inf
    for curve in page["curves"]:
        assert all(low is None or low >= 0.0 for low in curve["low"])


def test_the_window_and_the_first_point_are_the_same_for_every_curve(lengths: Path) -> None:
    page = report.gather(open_read_only(lengths), 100, replays=False)
    # the shortest arm plans 300 generations < 4 x 100: a window of 300 // 4 = 75 for all
    assert page["window_used"] == 75 == effective_window(100, 300)
    short, long = page["curves"]
    assert (short["key"], long["key"]) == ("stepwise generations=300", "stepwise generations=600")
    assert short["label"] == "stepwise generations=300, n=2" and short["runs"] == 2
    assert short["generations"] == list(range(74, 300))
    assert long["generations"] == list(range(74, 600))
    # at g = 74 one run averages 50 ones and 25 twos (4/3), the other 4: mean 8/3
    assert math.isclose(short["mean"][0], (4.0 + 100.0 / 75.0) / 2.0, rel_tol=1e-12)
    assert long["runs_per_point"] == [2] * 526


def test_a_curve_is_over_the_finished_runs_while_others_run_and_bands_stay_above_zero(
    partial: Path,
) -> None:
    page = report.gather(open_read_only(partial), 100, include_unfinished=True, replays=False)
    stepwise, no_critic = page["curves"]
    assert stepwise["label"] == "stepwise, n=1 finished (1 running, not drawn)"
    assert (stepwise["runs"], stepwise["runs_finished"]) == (2, 1)
    # window 75 (300 planned), drawn from 74 to 299 over the finished run alone (its last
    # 250 scores are 2, so its last point is 2), and one run has no band
    assert stepwise["generations"] == list(range(74, 300))
    assert stepwise["runs_per_point"] == [1] * 226
    assert stepwise["mean"][-1] == 2.0 and stepwise["low"] == [None] * 226
    # the two runs together (as when both are running): their averages at g = 259 are 2 and
    # 4; mean 3, t half-width 12.706 x SD / sqrt 2 = 12.706; the unclipped low would be
    # -9.7: G cannot be negative, so 0
    both = curve_over_runs([np.full(300, 2.0), np.full(260, 4.0)], 75, score_range())
    assert list(both.generations) == list(range(74, 260))
    assert math.isclose(both.mean[-1], 3.0, rel_tol=1e-12)
    assert both.low[-1] == 0.0 and min(both.low) == 0.0
    assert math.isclose(both.high[-1], 3.0 + T2, rel_tol=1e-9)
    # no_critic's one run has logged 1 generation: no full window yet, nothing drawn
    assert no_critic["generations"] == [] and no_critic["runs_per_point"] == []
    [variant] = [v for v in page["variants"] if v["key"] == "no_critic"]
    [run] = variant["runs"]
    assert run["converged_score"] is None and run["converged_ready"] is False


def test_the_critic_error_band_is_clipped_at_zero(lengths: Path) -> None:
    reader = open_read_only(lengths)
    arms, used = arm_curves(reader, selected_runs(reader), 100, critics=True)
    assert used == 75
    for arm in arms:
        error = arm.critic_error
        # errors 0.01 and 4.0: mean 2.005, half-width 12.706 x 3.99 / 2 -> low clipped at 0
        assert np.allclose(error.mean, 2.005) and np.all(error.low == 0.0)
        assert np.allclose(error.high, 2.005 + T2 * 3.99 / 2.0)
        assert arm.has_critic and len(arm.critic_f.generations) == len(arm.score.generations)


def test_a_band_is_clipped_to_both_ends_of_a_range() -> None:
    rows = [np.array([0.0, 0.0, 1.0, 1.0]), np.array([1.0, 1.0, 1.0, 1.0])]
    points = curve_over_runs(rows, 2, (0.0, 1.0))
    # window 2, first point g = 1: runs average (0, 0.5, 1) and (1, 1, 1)
    assert points.generations.tolist() == [1, 2, 3]
    assert points.mean.tolist() == [0.5, 0.75, 1.0]
    half = t_multiplier(2) * 0.5  # SD of (0, 1) is 1/sqrt 2, / sqrt 2 -> 0.5
    assert points.low.tolist() == [0.0, 0.0, 1.0] and points.high.tolist() == [1.0, 1.0, 1.0]
    assert half > 1.0  # so both ends were clipped
    unclipped = curve_over_runs(rows, 2)
    assert math.isclose(unclipped.low[0], 0.5 - half, rel_tol=1e-12)
