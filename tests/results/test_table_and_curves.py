"""bfc-results on hand-made databases: the table arithmetic and the curves PNG.

The commands run in this process (typer's CliRunner on the app the console script calls)."""

from __future__ import annotations

import json
import math
import uuid
from pathlib import Path

from typer.testing import CliRunner

from bfc.coordinator.results.cli import app as results_app
from bfc.coordinator.results.table import mean_and_half_width, table_rows
from bfc.coordinator.run_records import EvaluationRecord, GenerationRecord, RunConfig
from bfc.coordinator.store.reads import open_read_only
from bfc.coordinator.store.results_store import ResultsStore, open_database


def results(*arguments: str, check: bool = False):
    """``bfc-results ARGUMENTS``: its exit_code, stdout and stderr (``check``: it exited 0)."""
    done = CliRunner().invoke(results_app, list(arguments))
    if done.exception is not None and not isinstance(done.exception, SystemExit):
        raise done.exception  # a crash, not an exit code
    assert not check or done.exit_code == 0, done.output
    return done


def make_database(path: Path) -> None:
    """Two stepwise runs and one no_critic run with known scores.

    stepwise seed 0: 300 generations, score 1 for g < 50 and 2 after: last 250 all 2 -> 2.0
    stepwise seed 1: 300 generations, score 4 everywhere -> 4.0
    no_critic seed 0: only 10 generations of 0.5 -> 0.5 (fewer than 250: mean of those)
    """
    db = open_database(path)
    store = ResultsStore(db, "etest")
    store.create_experiment("test", "0", "host")
    configs = [(RunConfig("stepwise", 0, 0, 300), "published"),
               (RunConfig("stepwise", 1, 0, 300), "published"),
               (RunConfig("no_critic", 0, 0, 10), "published")]
    ids = store.create_runs(configs, "0")
    scores = {ids[0]: lambda g: 1.0 if g < 50 else 2.0, ids[1]: lambda g: 4.0,
              ids[2]: lambda g: 0.5}
    for run_id, (config, _) in zip(ids, configs, strict=True):
        for generation in range(config.generations):
            score = scores[run_id](generation)
            store.add_generation(run_id, GenerationRecord(
                generation, score, None, 0.0, 0.0, 0.0, 0.0, None, None, 0.0), generation + 1)
        store.set_status(run_id, "completed")
    store.add_evaluation(ids[0], EvaluationRecord(100, 1.5, 1.0))
    store.add_evaluation(ids[1], EvaluationRecord(100, 3.5, 1.0))
    store.flush()
    db.close()


def test_mean_and_half_width_by_hand() -> None:
    # values 2 and 4: mean 3, sample SD sqrt(2), half-width 1.96 * sqrt(2) / sqrt(2) = 1.96
    mean, half = mean_and_half_width([2.0, 4.0])
    assert mean == 3.0 and math.isclose(half, 1.96, rel_tol=1e-15)
    assert mean_and_half_width([5.0]) == (5.0, None)
    assert mean_and_half_width([]) == (None, None)


def test_table_rows_on_a_known_database(tmp_path: Path) -> None:
    path = tmp_path / "known.db"
    make_database(path)
    rows = table_rows(open_read_only(path))
    assert [row["variant"] for row in rows] == ["stepwise", "no_critic"]  # Table 1 order
    stepwise, no_critic = rows
    assert stepwise["runs"] == 2 and stepwise["converged_mean"] == 3.0
    # n = 2: the t interval's multiplier is t(0.975, 1) = 12.706, not 1.96
    assert math.isclose(stepwise["converged_ci95"], 12.7062047, rel_tol=1e-6)
    assert math.isclose(stepwise["converged_se196"], 1.96, rel_tol=1e-12)
    assert stepwise["evaluation_mean"] == 2.5
    assert math.isclose(stepwise["evaluation_ci95"], 12.7062047, rel_tol=1e-6)
    # 300 generations is not the paper's configuration: no paper figure, no overlap
    assert stepwise["generations"] == 300 and stepwise["paper_configuration"] is False
    assert (stepwise["paper_mean"], stepwise["paper_ci95"]) == (None, None)
    assert stepwise["agrees_with_paper"] is None
    assert no_critic["converged_mean"] == 0.5 and no_critic["converged_ci95"] is None
    assert no_critic["agrees_with_paper"] is None


def test_table_json_and_curves_png_from_the_cli(tmp_path: Path) -> None:
    path = tmp_path / "known.db"
    make_database(path)
    listing = results("table", "--db", str(path), "--json", check=True)
    rows = json.loads(listing.stdout)
    for row in rows:
        assert {"variant", "runs", "converged_mean", "converged_ci95", "paper_mean",
                "paper_ci95"} <= set(row)
    png = tmp_path / "curves.png"
    results("curves", "--db", str(path), "--out", str(png), check=True)
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    import matplotlib.image

    image = matplotlib.image.imread(png)
    assert image.shape[0] > 400 and image.shape[1] > 600


def test_results_on_a_missing_database_is_a_clear_error(tmp_path: Path) -> None:
    done = results("runs", "--db", str(tmp_path / "none.db"))
    assert done.exit_code == 2 and "does not exist" in done.stderr


def _constant_database(path: Path, scores: dict[tuple[str, int], float], sensing: str) -> None:
    """One completed 250-generation run per (variant, seed), logging a constant score."""
    db = open_database(path)
    store = ResultsStore(db, "e" + uuid.uuid4().hex[:10])
    store.create_experiment("test", "0", "host")
    keys = list(scores)
    code = {"published": 0, "corrected": 1}[sensing]
    ids = store.create_runs(((RunConfig(v, s, code, 250), sensing) for v, s in keys), "0")
    for run_id, key in zip(ids, keys, strict=True):
        for generation in range(250):
            store.add_generation(run_id, GenerationRecord(
                generation, scores[key], None, 0.0, 0.0, 0.0, 0.0, None, None, 0.0), generation + 1)
        store.set_status(run_id, "completed")
    store.flush()
    db.close()


def test_compare_pairs_seeds_across_databases_and_variants(tmp_path: Path) -> None:
    from bfc.coordinator.results.compare import compare_rows

    first, baseline = tmp_path / "first.db", tmp_path / "baseline.db"
    _constant_database(first, {("stepwise", 0): 3.0, ("stepwise", 1): 4.5, ("stepwise", 7): 9.0,
                               ("no_critic", 0): 1.0, ("no_critic", 1): 2.0}, "corrected")
    _constant_database(baseline, {("stepwise", 0): 2.0, ("stepwise", 1): 4.0,
                                  ("no_critic", 0): 1.5, ("no_critic", 1): 1.0}, "published")
    rows = compare_rows(open_read_only(first), open_read_only(baseline))
    assert [row["variant"] for row in rows] == ["stepwise", "no_critic"]  # Table 1 order
    stepwise, no_critic = rows
    # stepwise: differences 1.0 and 0.5 (seed 7 has no partner): mean 0.75, sample SD
    # sqrt(0.125), half-width t(0.975, 1) * sqrt(0.125) / sqrt(2) = 12.706 * 0.25
    assert stepwise["pairs"] == 2 and stepwise["seeds"] == [0, 1] and stepwise["unpaired"] == 1
    assert stepwise["difference_mean"] == 0.75
    assert math.isclose(stepwise["difference_ci95"], 12.7062047 * 0.25, rel_tol=1e-6)
    assert (stepwise["mean"], stepwise["baseline_mean"]) == (3.75, 3.0)
    assert (stepwise["higher"], stepwise["lower"]) == (2, 0)
    assert (stepwise["sensing"], stepwise["baseline_sensing"]) == (["corrected"], ["published"])
    # no_critic: -0.5 and +1.0
    assert no_critic["difference_mean"] == 0.25
    assert (no_critic["higher"], no_critic["lower"]) == (1, 1)
    # one variant against another in one database: stepwise - no_critic = 2.0, 2.5
    (row,) = compare_rows(open_read_only(first), variant="stepwise", baseline_variant="no_critic")
    assert row["pairs"] == 2 and row["difference_mean"] == 2.25


def test_compare_from_the_cli_and_its_errors(tmp_path: Path) -> None:
    first, baseline = tmp_path / "first.db", tmp_path / "baseline.db"
    _constant_database(first, {("stepwise", 0): 3.0, ("stepwise", 1): 4.5}, "corrected")
    _constant_database(baseline, {("stepwise", 0): 2.0, ("stepwise", 1): 4.0}, "published")
    command = ["compare", "--db", str(first)]
    done = results(*command, "--baseline-db", str(baseline), "--json", check=True)
    (row,) = json.loads(done.stdout)
    assert row["variant"] == "stepwise" and row["difference_mean"] == 0.75
    done = results(*command, "--baseline-db", str(baseline), "--markdown", check=True)
    assert "| `stepwise` (corrected) | `stepwise` (published) | 2 |" in done.stdout
    neither = results(*command)
    assert neither.exit_code == 2 and "--baseline-db" in neither.stderr
    # two runs of one (variant, seed) on a side cannot be paired by seed
    _constant_database(first, {("stepwise", 0): 5.0}, "corrected")
    ambiguous = results(*command, "--baseline-db", str(baseline))
    assert ambiguous.exit_code == 2
    assert "more than one run of stepwise with seed 0" in ambiguous.stderr


def test_table_lists_the_extras_under_the_paper_rows_without_paper_columns(
    tmp_path: Path,
) -> None:
    from bfc.coordinator.results.table import markdown

    path = tmp_path / "extras.db"
    _constant_database(path, {("trajwise_kalman", 0): 3.0, ("trajwise", 0): 0.5,
                              ("no_critic", 0): 1.0}, "published")
    rows = table_rows(open_read_only(path))
    assert [row["variant"] for row in rows] == ["trajwise", "no_critic", "trajwise_kalman"]
    assert [row["in_paper"] for row in rows] == [True, True, False]
    extra = rows[2]
    assert extra["paper_row"] is None and extra["paper_mean"] is None
    assert extra["agrees_with_paper"] is None
    text = markdown(rows)
    paper_part, extras_part = text.split("Not in the paper:")
    assert "`trajwise`" in paper_part and "`trajwise_kalman`" not in paper_part
    assert "| `trajwise_kalman` | published | 250 | 1 | 3.00 | - |" in extras_part
    assert "paper" not in extras_part.split("\n", 3)[2]  # the extras' header has no paper column
