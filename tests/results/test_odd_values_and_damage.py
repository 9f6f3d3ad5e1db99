"""``bfc-results`` never shows a traceback: stored values a run should never have (NULL, NaN,
+-inf, text in a numeric column) are shown as such and left out of every mean, and a damaged
or foreign file is one ``error:`` line with exit code 2. In-process (typer's CliRunner)."""

from __future__ import annotations

import json
import math
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from bfc.coordinator.results.cli import app
from bfc.coordinator.results.statistics import mean_and_se, smooth, t_band
from bfc.coordinator.run_records import EvaluationRecord, GenerationRecord, RunConfig
from bfc.coordinator.store.results_store import ResultsStore, open_database

runner = CliRunner()
GENERATIONS = 300
#: (variant, seed) -> the constant part of its logged score
SCORES = {("stepwise", 0): 4.0, ("stepwise", 1): 5.0, ("no_critic", 0): 2.0,
          ("no_critic", 1): 3.0}
INFINITY = math.inf


def make_database(path: Path) -> dict[tuple[str, int], int]:
    """Completed runs of 300 generations, a final evaluation each; (variant, seed) -> run id."""
    db = open_database(path)
    store = ResultsStore(db, "etest")
    store.create_experiment("test", "0", "host", {"python": "3.x"})
    keys = list(SCORES)
    ids = store.create_runs(((RunConfig(v, s, 0, GENERATIONS), "published") for v, s in keys),
                            "0")
    for run_id, key in zip(ids, keys, strict=True):
        for generation in range(GENERATIONS):
            store.add_generation(run_id, GenerationRecord(
                generation, SCORES[key], 0.5, 1.5, 2.5, 0.0, 0.0, 1.0, 0.25, 0.01),
                generation + 1)
        store.add_evaluation(run_id, EvaluationRecord(10, SCORES[key] + 0.5, 0.1))
        store.set_status(run_id, "completed")
    store.flush()
    db.close()
    return dict(zip(keys, ids, strict=True))


@pytest.fixture(scope="module")
def odd(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[tuple[str, int], int]]:
    """stepwise seed 0: a NULL, a NaN, a text 'NaN', +inf and -inf among its last scores and
    +inf critic values; stepwise seed 1: an evaluation of -inf; no_critic seed 1: every score
    NULL in its last 250 generations and a NULL evaluation."""
    path = tmp_path_factory.mktemp("odd") / "odd.db"
    ids = make_database(path)
    odd_run, bad_evaluation, empty = ids[("stepwise", 0)], ids[("stepwise", 1)], ids[
        ("no_critic", 1)]
    connection = sqlite3.connect(path)
    with connection:
        update = "update generations set score = ? where run_id = ? and generation = ?"
        connection.execute(update, [None, odd_run, 290])
        connection.execute(update, [float("nan"), odd_run, 291])  # SQLite stores NULL
        connection.execute(update, ["NaN", odd_run, 292])  # text in a REAL column
        connection.execute("update generations set score = ?, critic_f = ?, critic_error = ? "
                           "where run_id = ? and generation = 293",
                           [INFINITY, INFINITY, -INFINITY, odd_run])
        connection.execute(update, [-INFINITY, odd_run, 294])
        connection.execute("update evaluations set mean_return = ? where run_id = ?",
                           [-INFINITY, bad_evaluation])
        connection.execute("update evaluations set mean_return = null where run_id = ?", [empty])
        connection.execute("update generations set score = null where run_id = ? and "
                           f"generation >= {GENERATIONS - 250}", [empty])
    connection.close()
    return path, ids


def invoke(*arguments: str):
    result = runner.invoke(app, list(arguments))
    assert result.exception is None or isinstance(result.exception, SystemExit), (
        result.exception, result.output)
    return result


def test_runs_leave_odd_scores_out_of_the_converged_score(odd) -> None:
    path, ids = odd
    result = invoke("runs", "--db", str(path), "--json")
    assert result.exit_code == 0, result.output
    rows = {row["run_id"]: row for row in json.loads(result.stdout)}  # strict JSON
    assert rows[ids[("stepwise", 0)]]["converged_score"] == pytest.approx(4.0)
    assert rows[ids[("stepwise", 0)]]["converged_left_out"] == 5
    assert rows[ids[("no_critic", 1)]]["converged_score"] is None
    terminal = invoke("runs", "--db", str(path))
    assert terminal.exit_code == 0
    assert "n/a" in terminal.stdout and "4.000" in terminal.stdout
    assert "left out" in terminal.stderr and len(terminal.stderr.splitlines()) == 1


def test_generations_show_the_stored_values_and_json_stays_json(odd) -> None:
    path, ids = odd
    run = str(ids[("stepwise", 0)])
    table = invoke("generations", run, "--db", str(path), "--last", "10")
    assert table.exit_code == 0, table.output
    assert "inf" in table.stdout and "-inf" in table.stdout
    rows = json.loads(invoke("generations", run, "--db", str(path), "--json", "--last", "10")
                      .stdout)
    by_generation = {row["generation"]: row for row in rows}
    assert [by_generation[g]["score"] for g in range(290, 295)] == [None] * 5
    assert by_generation[293]["critic_f"] is None and by_generation[295]["score"] == 4.0
    csv = invoke("generations", run, "--db", str(path), "--csv", "--last", "10")
    assert csv.exit_code == 0 and "inf" in csv.stdout


def test_table_means_leave_non_finite_values_out_in_every_format(odd) -> None:
    path, _ = odd
    result = invoke("table", "--db", str(path), "--json")
    assert result.exit_code == 0, result.output
    rows = {row["variant"]: row for row in json.loads(result.stdout)}
    # stepwise: seeds 0 and 1 converge to 4 and 5; only seed 0's evaluation (4.5) is finite
    assert rows["stepwise"]["converged_mean"] == pytest.approx(4.5)
    assert rows["stepwise"]["evaluation_mean"] == pytest.approx(4.5)
    assert rows["stepwise"]["evaluation_runs"] == 1
    # no_critic: seed 1 has no finite score in its window and a NULL evaluation
    assert rows["no_critic"]["converged_mean"] == pytest.approx(2.0)
    assert rows["no_critic"]["runs_without_finite_score"] == 1
    assert "left out" in result.stderr
    for extra in ([], ["--markdown"]):
        shown = invoke("table", "--db", str(path), *extra)
        assert shown.exit_code == 0, shown.output
        assert "4.50" in shown.stdout and "inf" not in shown.stdout.replace("interval", "")


def test_compare_curves_and_report_work_with_odd_values(odd, tmp_path: Path) -> None:
    path, _ = odd
    for extra in ([], ["--json"], ["--markdown"]):
        compared = invoke("compare", "--db", str(path), "--variant", "stepwise",
                          "--baseline-variant", "no_critic", *extra)
        assert compared.exit_code == 0, compared.output
    [pair] = json.loads(invoke("compare", "--db", str(path), "--variant", "stepwise",
                               "--baseline-variant", "no_critic", "--json").stdout)
    assert pair["pairs"] == 1 and pair["difference_mean"] == pytest.approx(2.0)  # seed 0 only
    figure = tmp_path / "curves.svg"
    drawn = invoke("curves", "--db", str(path), "--out", str(figure), "--window", "10")
    assert drawn.exit_code == 0, drawn.output
    assert figure.stat().st_size > 1000
    page = tmp_path / "report.html"
    reported = invoke("report", "--db", str(path), "--out", str(page), "--window", "10")
    assert reported.exit_code == 0, reported.output
    text = page.read_text()
    assert "n/a" in text and "nan," not in text


def test_means_and_smoothing_leave_non_finite_values_out() -> None:
    assert mean_and_se([1.0, math.inf, None, 3.0, math.nan]) == (2.0, 1.0)
    assert mean_and_se([1e308, 1e308]) == (1e308, 0.0)  # no overflow in the sum
    assert mean_and_se([math.inf]) == (None, None)
    smoothed = smooth(np.array([[1.0, np.nan, 3.0, np.inf, np.nan, np.nan]]), 2)
    assert smoothed[0, :4].tolist() == [1.0, 1.0, 3.0, 3.0] and np.isnan(smoothed[0, 5])
    band = t_band(np.array([[1.0, np.nan], [3.0, 2.0], [5.0, np.nan]]))
    assert band[0] > 0 and np.isnan(band[1])


def damaged_copy(source: Path, target: Path) -> Path:
    """A copy of ``source`` with the header of a page in its middle overwritten."""
    data = bytearray(source.read_bytes())
    page_size = 4096
    middle = (len(data) // page_size // 2) * page_size
    data[middle:middle + 16] = b"\xff" * 16
    target.write_bytes(bytes(data))
    return target


@pytest.fixture(scope="module")
def broken(tmp_path_factory: pytest.TempPathFactory, odd) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("broken")
    junk = folder / "junk.db"
    junk.write_bytes(b"this is not an SQLite database at all\n" * 200)
    return {"damaged": damaged_copy(odd[0], folder / "damaged.db"), "junk": junk}


COMMANDS = [["runs"], ["runs", "--json"], ["generations", "1"], ["table"], ["table", "--json"],
            ["table", "--markdown"], ["compare", "--variant", "stepwise", "--baseline-variant",
                                      "no_critic"],
            ["curves", "--out", "{folder}/c.svg"], ["report", "--out", "{folder}/r.html"]]


@pytest.mark.parametrize("kind", ["damaged", "junk"])
def test_a_damaged_or_foreign_file_is_one_error_line(broken, kind: str, tmp_path: Path
                                                     ) -> None:
    path = broken[kind]
    before = path.read_bytes()
    for command in COMMANDS:
        arguments = [part.format(folder=tmp_path) for part in command]
        result = invoke(*arguments, "--db", str(path))
        assert result.exit_code == 2, (command, result.output)
        [line] = result.stderr.splitlines()
        assert line.startswith("error: ") and str(path) in line, line
        expected = "is damaged" if kind == "damaged" else "is not an SQLite database"
        assert expected in line, line
        if kind == "damaged":
            assert ".recover" in line
    assert path.read_bytes() == before
    assert sorted(file.name for file in path.parent.iterdir()) == ["damaged.db", "junk.db"]
    assert list(tmp_path.iterdir()) == []  # no figure, no page


def test_compare_names_which_of_two_databases_is_damaged(odd, broken) -> None:
    result = invoke("compare", "--db", str(odd[0]), "--baseline-db", str(broken["damaged"]))
    assert result.exit_code == 2, result.output
    [line] = result.stderr.splitlines()
    assert line.startswith(f"error: {broken['damaged']} is damaged"), line
