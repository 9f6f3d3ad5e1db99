"""``bfc-results diff`` (issue 23 §2) on real databases made by real ``bfc-coordinator start``
runs (in this process: tests/support/processes.py start_in_process, over Zenoh on loopback).

All runs have seed 5 and 30 generations (5 evaluation episodes) unless said otherwise; in
``one.db``: 1 ``stepwise``, 2 ``stepwise_ens``, 3 ``stepwise`` with ``cem.kl_weight=5``,
4 ``stepwise`` of 20 generations, 5 ``stepwise`` with ``domain.steps=50``, 6 ``stepwise``
with 8 evaluation episodes; in ``two.db``: 1 ``stepwise`` again, the same config and seed as
one.db's run 1. What each diff finds is
checked against the stored rows themselves, read here with sqlite3.
"""

from __future__ import annotations

import json
import shutil
import sqlite3
import struct
from pathlib import Path

import pytest
from typer.testing import CliRunner

from bfc.coordinator.results.cli import app
from tests.support.processes import start_in_process

runner = CliRunner()
RUN = ("--seed", "5", "--workers", "1")
COLUMNS = ("score", "trace_lambda", "mean_fitness", "best_fitness", "mean_return",
           "best_return", "critic_f", "critic_error")


@pytest.fixture(scope="module")
def databases(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    folder = tmp_path_factory.mktemp("diff")
    one, two = folder / "one.db", folder / "two.db"
    for db, arguments in (
            (one, ("--variant", "stepwise,stepwise_ens", "--generations", "30")),
            (one, ("--variant", "stepwise", "--generations", "30", "--set", "cem.kl_weight=5")),
            (one, ("--variant", "stepwise", "--generations", "20")),
            (one, ("--variant", "stepwise", "--generations", "30", "--set", "domain.steps=50")),
            (one, ("--variant", "stepwise", "--generations", "30", "--evaluation-episodes", "8")),
            (two, ("--variant", "stepwise", "--generations", "30"))):
        if "--evaluation-episodes" not in arguments:
            arguments += ("--evaluation-episodes", "5")
        code, stderr = start_in_process(db, *arguments, *RUN)
        assert code == 0, stderr
    with sqlite3.connect(one) as connection:
        assert connection.execute("select id, variant, generations from runs order by id"
                                  ).fetchall() == [
            (1, "stepwise", 30), (2, "stepwise_ens", 30), (3, "stepwise", 30),
            (4, "stepwise", 20), (5, "stepwise", 30), (6, "stepwise", 30)]
    return one, two


def execute(db: Path, sql: str) -> None:
    """Run ``sql`` on ``db`` and close it (its WAL checkpointed into the file)."""
    connection = sqlite3.connect(db)
    try:
        with connection:
            connection.execute(sql)
    finally:
        connection.close()


def diff(*arguments: str) -> tuple[int, str, str]:
    done = runner.invoke(app, ["diff", *arguments])
    assert done.exception is None or isinstance(done.exception, SystemExit), done.output
    return done.exit_code, done.stdout, done.stderr


def diff_json(*arguments: str) -> tuple[int, dict]:
    code, out, err = diff(*arguments, "--json")
    assert code in (0, 1), err
    return code, json.loads(out)


def rows(db: Path, run_id: int) -> list[tuple]:
    with sqlite3.connect(db) as connection:
        return connection.execute(f"select generation, {', '.join(COLUMNS)} from generations "
                                  "where run_id = ? order by generation", [run_id]).fetchall()


def bits(value) -> bytes | None:
    return None if value is None else struct.pack("<d", value)


def first_differing(a: list[tuple], b: list[tuple]) -> int:
    return next(x[0] for x, y in zip(a, b, strict=False)
                if list(map(bits, x[1:])) != list(map(bits, y[1:])))


def test_the_same_config_and_seed_in_two_databases_are_equal(databases) -> None:
    one, two = databases
    assert rows(one, 1) == rows(two, 1)  # the premise, by the stored rows
    code, out, _ = diff("1", "1", "--db", str(one), "--db-b", str(two))
    assert code == 0
    assert "equal: all 30 generations rows and the evaluation are the same, bit for bit" in out
    assert "configs: the same" in out
    code, report = diff_json("1", "1", "--db", str(one), "--db-b", str(two))
    assert code == 0 and report["equal"] and report["rebuild"] is None
    # rebuilt to a chosen generation, every stage of it is equal too
    code, report = diff_json("1", "1", "--db", str(one), "--db-b", str(two),
                             "--generation", "4")
    assert code == 0 and report["equal"]
    assert report["rebuild"]["generation"] == 4 and report["rebuild"]["steps"] == 6
    assert all(stage["equal"] for stage in report["rebuild"]["stages"])
    assert report["rebuild"]["earliest"] is None


def test_one_parameter_changed_parts_at_the_cem_update(databases) -> None:
    """kl_weight weighs the CEM's fit (docs/method.md §2.2): generation 0's policies,
    episodes, tables and fitness are the same, its CEM state is not, so its logging episode
    (drawn from the new populations) and its row differ."""
    one, _ = databases
    expected = first_differing(rows(one, 1), rows(one, 3))
    code, report = diff_json("1", "3", "--db", str(one))
    assert code == 1 and not report["equal"]
    assert report["rows"]["first_differing_generation"] == expected == 0
    assert report["config_differences"] == [{"key": "cem.kl_weight", "a": 10.0, "b": 5.0}]
    rebuild = report["rebuild"]
    assert rebuild["stored_rows_not_computed"] == []
    stages = {stage["stage"]: stage for stage in rebuild["stages"]}
    for same in ("policies", "trajectories", "critic tables", "critic fitness"):
        assert stages[same]["equal"], same
    assert rebuild["first_stage"]["stage"] == "CEM state"
    assert rebuild["first_stage"]["what"] == "move alpha"
    assert rebuild["earliest"] == rebuild["first_stage"]
    assert not stages["generation record"]["equal"]
    # each column's largest difference and its generation, as the stored rows give them
    a, b = rows(one, 1), rows(one, 3)
    for index, column in enumerate(report["rows"]["columns"], start=1):
        gaps = [(abs(x[index] - y[index]), x[0]) for x, y in zip(a, b, strict=True)
                if x[index] is not None and bits(x[index]) != bits(y[index])]
        if gaps:
            largest = max(gap for gap, _ in gaps)
            assert column["largest"] == largest
            assert column["largest_at"] == next(g for gap, g in gaps if gap == largest)
            assert column["differing"] == len(gaps)
        else:
            assert column["differing"] == 0


def test_the_stepwise_pair_parts_in_the_critic_not_in_the_episodes(databases) -> None:
    """stepwise and stepwise_ens log the same scores, and their critic_f differs in the last
    bits (docs/method.md §4.4.8): the policies and episodes are the same, the critic's
    values are not."""
    one, _ = databases
    a, b = rows(one, 1), rows(one, 2)
    assert [row[1] for row in a] == [row[1] for row in b]  # the same scores
    expected = first_differing(a, b)
    code, out, _ = diff("1", "2", "--db", str(one))
    assert code == 1
    assert f"rows: first differ at generation {expected}" in out
    code, report = diff_json("1", "2", "--db", str(one))
    assert report["rows"]["first_differing_generation"] == expected
    columns = {column["column"]: column for column in report["rows"]["columns"]}
    assert columns["score"]["differing"] == 0 and columns["critic_f"]["differing"] > 0
    assert 0 < columns["critic_f"]["largest"] < 1e-12
    assert report["config_differences"] == [{"key": "variant", "a": "stepwise",
                                            "b": "stepwise_ens"}]
    rebuild = report["rebuild"]
    assert rebuild["stored_rows_not_computed"] == []
    stages = {stage["stage"]: stage for stage in rebuild["stages"]}
    assert stages["policies"]["equal"] and stages["trajectories"]["equal"]
    assert stages["logging team"]["equal"] and stages["logging trajectory"]["equal"]
    assert stages["CEM state"]["equal"]  # the same ranking, so the same update
    first = rebuild["first_stage"]
    assert first["stage"] == "critic tables" and first["what"] == "move values"
    assert 0 < first["largest"] < 1e-12 and first["a"] != first["b"]
    assert float(first["a"]) != float(first["b"])  # repr precision: the bits show
    # inside the runs the tables part already at generation 0, before any row shows it
    assert rebuild["earliest"]["generation"] == 0 < expected
    assert rebuild["earliest"]["stage"] == "critic tables"
    assert ("first difference there: generation "
            f"{expected}, critic tables: move values") in out


def test_runs_of_other_lengths_compare_the_rows_both_have(databases) -> None:
    one, _ = databases
    assert rows(one, 4) == rows(one, 1)[:20]  # the premise: the first 20 are equal
    code, out, _ = diff("1", "4", "--db", str(one))
    assert code == 1
    assert "only the 20 both have are compared" in out
    assert "rows: the 20 both runs have are equal" in out
    code, report = diff_json("1", "4", "--db", str(one))
    assert report["rows"]["only_a"] == 10 and report["evaluation"]
    assert report["config_differences"] == [{"key": "generations", "a": 30, "b": 20}]
    assert "different generation counts" in report["rebuild"]["skipped"]


def test_runs_of_other_domains_say_what_cannot_be_compared(databases) -> None:
    one, _ = databases
    code, report = diff_json("1", "5", "--db", str(one))
    assert code == 1
    assert report["config_differences"] == [{"key": "domain.steps", "a": 100, "b": 50}]
    rebuild = report["rebuild"]
    assert rebuild["first_stage"]["stage"] == "trajectories"  # the same policies
    assert rebuild["first_stage"]["largest"] is None  # 100 steps against 50
    assert rebuild["first_stage"]["a"] == "uint8[50, 4, 100]"
    assert rebuild["first_stage"]["b"] == "uint8[50, 4, 50]"


def test_equal_rows_and_other_evaluations_rebuild_to_the_evaluation(databases) -> None:
    """8 evaluation episodes instead of 5 change no row (docs/method.md §5.3: the
    evaluation's teams are fresh samples after the last generation), only the evaluation."""
    one, _ = databases
    assert rows(one, 6) == rows(one, 1)
    code, out, _ = diff("1", "6", "--db", str(one))
    assert code == 1
    assert "the final evaluation, stage by stage" in out
    _, report = diff_json("1", "6", "--db", str(one))
    assert report["rows"]["first_differing_generation"] is None
    assert {"column": "episodes", "a": "5", "b": "8"} in report["evaluation"]
    rebuild = report["rebuild"]
    assert rebuild["evaluation"] and rebuild["generation"] == 30 and rebuild["steps"] == 31
    first = rebuild["first_stage"]
    assert (first["stage"], first["what"]) == ("evaluation policies", "move policies")
    assert first["largest"] is None  # 5 teams against 8: not comparable element by element
    assert rebuild["earliest"] == first  # every generation before it is equal inside


def test_rows_this_code_does_not_compute_are_named(databases, tmp_path: Path) -> None:
    """A copy with one stored value changed (as other code might have written it): the
    diff names the run whose rows are not this code's, and names no stage."""
    one, _ = databases
    changed = tmp_path / "changed.db"
    shutil.copy(one, changed)
    execute(changed, "update generations set critic_f = critic_f + 1e-9 "
                     "where run_id = 1 and generation = 7")
    code, out, _ = diff("1", "1", "--db", str(one), "--db-b", str(changed))
    assert code == 1
    assert ("run 1's stored rows are not what this code computes from its config: first "
            "differs at generation 7 (critic_f: stored") in out
    assert "stage by stage" not in out
    _, report = diff_json("1", "1", "--db", str(one), "--db-b", str(changed))
    [wrong] = report["rebuild"]["stored_rows_not_computed"]
    assert (wrong["side"], wrong["generation"], wrong["column"]) == ("B", 7, "critic_f")
    assert report["rebuild"]["first_stage"] is None and report["rebuild"]["stages"] is None


def test_rows_only(databases) -> None:
    one, _ = databases
    code, report = diff_json("1", "2", "--db", str(one), "--no-rebuild")
    assert code == 1 and report["rebuild"] is None
    assert report["rows"]["first_differing_generation"] is not None


def test_bad_input_is_one_line_exit_2_and_writes_nothing(databases, tmp_path: Path) -> None:
    one, _ = databases
    before = one.read_bytes()
    empty = tmp_path / "empty.db"
    shutil.copy(one, empty)
    execute(empty, "delete from generations where run_id = 2")
    empty_bytes = empty.read_bytes()
    foreign = tmp_path / "foreign.db"
    execute(foreign, "create table notes (text)")
    cases = [
        (("1", "99", "--db", str(one)), f"error: there is no run 99 in {one}"),
        (("1", "2", "--db", str(one), "--db-b", str(foreign)),
         "is not a bfc results database"),
        (("1", "2", "--db", str(one), "--db-b", str(empty)),
         f"error: run 2 in {empty} has no generations rows yet"),
        (("1", "1", "--db", str(one)), "error: run 1 of"),
        (("1", "2", "--db", str(one), "--generation", "30"),
         "error: --generation 30: the runs have generations 0 to 29"),
        (("1", "2", "--db", str(one), "--generation", "3", "--no-rebuild"), "error:"),
        (("1", "2", "--db", str(tmp_path / "missing.db")), "does not exist"),
    ]
    for arguments, words in cases:
        code, out, err = diff(*arguments)
        assert code == 2, (arguments, out, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and words in lines[0], (arguments, err)
        assert out == ""
    assert one.read_bytes() == before and empty.read_bytes() == empty_bytes
    assert not (tmp_path / "missing.db").exists()
    for path in (one, empty):  # a read-only reader may leave an empty -wal, never a row
        wal = Path(f"{path}-wal")
        assert not wal.exists() or wal.stat().st_size == 0
