"""End to end: real coordinator and worker processes over Zenoh on loopback, real SQLite;
whoever rolls out (local threads, local worker processes, external workers, one killed), the
rows are the same. The references, the commands refused before they serve anything and the
``status`` query run in this process (tests/support/processes.py: start_in_process): they
are not about processes."""

from __future__ import annotations

import json
import signal
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from tests.support.processes import (
    count,
    environment,
    free_port,
    generation_rows,
    run_coordinator,
    start_coordinator,
    start_in_process,
    start_worker,
    wait_for,
)

SAME_SEED = ("--variant", "stepwise", "--generations", "20", "--runs", "2", "--seed", "7",
             "--evaluation-episodes", "10")
EVALUATIONS = "select run_id, episodes, mean_return, sd_return from evaluations order by run_id"


def _rows(db: Path, sql: str) -> list[tuple]:
    with sqlite3.connect(db) as connection:
        return connection.execute(sql).fetchall()


@pytest.fixture(scope="module")
def one_thread(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """SAME_SEED rolled out by one local thread: the reference of the arrangements below."""
    db = tmp_path_factory.mktemp("one") / "one.db"
    code, stderr = start_in_process(db, *SAME_SEED, "--workers", "1")
    assert code == 0, stderr
    assert len(generation_rows(db)) == 40
    assert count(db, "select count(*) from evaluations") == 2
    return db


def assert_same_rows(one: Path, other: Path) -> None:
    assert generation_rows(one) == generation_rows(other)
    assert _rows(one, EVALUATIONS) == _rows(other, EVALUATIONS)
    assert count(other, "select count(*) from runs where status = 'completed'") == 2


@pytest.mark.slow
def test_same_seed_same_rows_with_three_local_threads(tmp_path: Path, one_thread: Path) -> None:
    """Local rollout threads only (in this process: threads, not processes, are the point)."""
    other = tmp_path / "other.db"
    code, stderr = start_in_process(other, *SAME_SEED, "--workers", "3")
    assert code == 0, stderr
    assert_same_rows(one_thread, other)


@pytest.mark.integration
@pytest.mark.slow
def test_same_seed_same_rows_with_local_worker_processes_only(tmp_path: Path,
                                                              one_thread: Path) -> None:
    """No rollout thread: the two worker processes that ``start --worker-processes 2``
    spawns join (``worker_joined``) and roll out every batch, over Zenoh."""
    other = tmp_path / "other.db"
    done = run_coordinator(other, *SAME_SEED, "--workers", "0", "--worker-processes", "2")
    assert done.returncode == 0, done.stderr
    assert_same_rows(one_thread, other)
    assert count(other, "select count(*) from events where kind = 'worker_joined'") >= 1


@pytest.mark.integration
@pytest.mark.slow
def test_same_seed_same_rows_with_threads_and_a_worker_process(tmp_path: Path,
                                                               one_thread: Path) -> None:
    """Two rollout threads and a worker process share the queue."""
    other = tmp_path / "other.db"
    done = run_coordinator(other, *SAME_SEED, "--workers", "2", "--worker-processes", "1")
    assert done.returncode == 0, done.stderr
    assert_same_rows(one_thread, other)


@pytest.mark.integration
@pytest.mark.slow
def test_contract_of_the_runs_listing_in_json(one_thread: Path) -> None:
    """``bfc-results runs --json`` of a finished sweep (two runs of 20 generations, seeds 7
    and 8): one object per run with these fields."""
    listing = subprocess.run(
        [sys.executable, "-m", "bfc.coordinator.results.cli", "runs", "--db", str(one_thread),
         "--json"],
        capture_output=True, text=True, env=environment(), check=True,
    )
    runs = json.loads(listing.stdout)
    assert [run["seed"] for run in runs] == [7, 8]
    for run in runs:
        assert {"run_id", "variant", "seed", "status", "generations", "converged_score"} <= set(run)
        assert run["generations"] == 20 and run["status"] == "completed"
        assert run["variant"] == "stepwise" and run["converged_score"] >= 0


@pytest.mark.integration
@pytest.mark.slow
def test_external_worker_and_sigkilled_worker_change_nothing(tmp_path: Path) -> None:
    """Two bfc-worker processes serve a coordinator that rolls out nothing itself; one is
    killed mid-run (a ``worker_lost`` event, its batch handed out again), the other is told to
    stop at the end; ``status`` answers while it serves (asked in this process, before the
    workers come: nothing advances meanwhile). The rows are one coordinator's alone."""
    arguments = ("--variant", "no_critic", "--generations", "60", "--runs", "2", "--seed", "3")
    reference = tmp_path / "reference.db"
    code, stderr = start_in_process(reference, *arguments, "--workers", "2")
    assert code == 0, stderr

    db, port = tmp_path / "disturbed.db", free_port()
    coordinator = start_coordinator(db, port, *arguments, "--workers", "0",
                                    log=tmp_path / "coordinator.log")
    processes = [coordinator]
    try:
        answers: list = []
        assert wait_for(lambda: answers.append(status(port)) or answers[-1].exit_code == 0,
                        120), answers[-1].output
        assert "2 run(s)" in answers[-1].stdout
        workers = [start_worker(port, log=tmp_path / f"worker{i}.log") for i in range(2)]
        processes += workers
        assert wait_for(lambda: count(db, "select count(*) from generations") >= 20, 120)
        workers[0].send_signal(signal.SIGKILL)
        workers[0].wait(10)
        assert count(db, "select count(*) from generations") < 120  # killed mid-run
        assert coordinator.wait(300) == 0
        assert workers[1].wait(30) == 0  # told to stop when the runs were done
    finally:
        for process in processes:
            if process.poll() is None:
                process.kill()
    assert count(db, "select count(*) from events where kind = 'worker_lost'") >= 1
    assert generation_rows(db) == generation_rows(reference)


def status(port: int):
    """``bfc-coordinator status`` (in this process: a client, not what is tested)."""
    from typer.testing import CliRunner

    from bfc.coordinator.app.commands import app

    return CliRunner().invoke(app, ["status", "--connect", f"tcp/127.0.0.1:{port}",
                                    "--timeout", "0.5"])


def test_unknown_variant_exits_non_zero_and_lists_valid_ones(tmp_path: Path) -> None:
    code, stderr = start_in_process(tmp_path / "x.db", "--variant", "nope", "--generations", "2")
    assert code != 0
    assert "nope" in stderr and "no_critic" in stderr and "stepwise" in stderr
    assert not (tmp_path / "x.db").exists()


@pytest.mark.parametrize(
    "arguments, expected",
    [
        (("--variant", "no_critic", "--generations", "0"), "--generations"),
        (("--variant", "no_critic", "--sensing", "psychic"), "published"),
        (("--variant", "no_critic", "--runs", "0"), "--runs"),
    ],
)
def test_bad_options_exit_non_zero_with_a_message(tmp_path: Path, arguments, expected) -> None:
    code, stderr = start_in_process(tmp_path / "x.db", *arguments)
    assert code != 0
    assert expected in stderr
    assert not (tmp_path / "x.db").exists()


def test_a_foreign_file_as_database_is_refused_and_left_intact(tmp_path: Path) -> None:
    db = tmp_path / "notes.db"
    db.write_bytes(b"these are my notes, not a database\n" * 50)
    before = db.read_bytes()
    code, stderr = start_in_process(db, "--variant", "no_critic", "--generations", "2",
                                    "--workers", "0")
    assert code == 2
    assert "not an SQLite database" in stderr
    assert db.read_bytes() == before


@pytest.mark.integration
@pytest.mark.slow
def test_every_registered_variant_runs_five_generations_end_to_end(tmp_path: Path) -> None:
    from bfc.coordinator.critics import paper_variant_names, variant_names

    db = tmp_path / "all.db"
    done = run_coordinator(db, "--variant", "extended", "--generations", "5", "--workers", "2",
                           "--evaluation-episodes", "10")
    assert done.returncode == 0, done.stderr
    names = variant_names()
    assert len(paper_variant_names()) == 11 and len(names) == 12
    for name in names:
        assert count(db, "select count(*) from generations g join runs on runs.id = g.run_id "
                         "where runs.variant = ? and runs.status = 'completed'", (name,)) == 5
    assert count(db, "select count(*) from evaluations where episodes = 10") == 12
    # critics report their F beside the true G; no_critic has no critic
    assert count(db, "select count(*) from generations where critic_f is null") == 5
