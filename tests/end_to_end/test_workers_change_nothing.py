"""End to end: real coordinator and worker processes over Zenoh on loopback, real SQLite."""

from __future__ import annotations

import json
import signal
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
    start_worker,
    wait_for,
)

pytestmark = pytest.mark.integration


def test_two_local_worker_processes_run_twenty_generations(tmp_path: Path) -> None:
    db = tmp_path / "results.db"
    done = run_coordinator(db, "--variant", "no_critic", "--generations", "20", "--workers", "0",
                           "--worker-processes", "2")
    assert done.returncode == 0, done.stderr
    assert count(db, "select count(*) from generations") == 20
    assert count(db, "select count(*) from runs where status = 'completed'") == 1
    assert count(db, "select count(*) from events where kind = 'worker_joined'") >= 1


def test_contract_two_runs_fifty_generations_and_results_json(tmp_path: Path) -> None:
    db = tmp_path / "x.db"
    done = run_coordinator(db, "--variant", "no_critic", "--generations", "50", "--runs", "2",
                           "--seed", "1", "--workers", "2")
    assert done.returncode == 0, done.stderr
    listing = subprocess.run(
        [sys.executable, "-m", "bfc.coordinator.results.cli", "runs", "--db", str(db), "--json"],
        capture_output=True, text=True, env=environment(), check=True,
    )
    runs = json.loads(listing.stdout)
    assert [run["seed"] for run in runs] == [1, 2]
    for run in runs:
        assert {"run_id", "variant", "seed", "status", "generations", "converged_score"} <= set(run)
        assert run["generations"] == 50 and run["status"] == "completed"
        assert run["variant"] == "no_critic" and run["converged_score"] >= 0


@pytest.mark.parametrize(
    "workers",
    [
        ("--workers", "3"),  # local rollout threads only
        ("--workers", "0", "--worker-processes", "3"),  # worker processes over Zenoh only
        ("--workers", "2", "--worker-processes", "1"),  # both, sharing the queue
    ],
    ids=["three-threads", "three-processes", "mixed"],
)
def test_same_seed_same_rows_whoever_rolls_out(tmp_path: Path, workers) -> None:
    arguments = ("--variant", "stepwise", "--generations", "20", "--runs", "2", "--seed", "7",
                 "--evaluation-episodes", "10")
    one, other = tmp_path / "one.db", tmp_path / "other.db"
    assert run_coordinator(one, *arguments, "--workers", "1").returncode == 0
    assert run_coordinator(other, *arguments, *workers).returncode == 0
    rows = generation_rows(one)
    assert len(rows) == 40
    assert rows == generation_rows(other)
    evaluations = "select run_id, episodes, mean_return, sd_return from evaluations order by run_id"
    assert count(one, "select count(*) from evaluations") == 2
    assert _rows(one, evaluations) == _rows(other, evaluations)


def _rows(db: Path, sql: str) -> list[tuple]:
    import sqlite3

    with sqlite3.connect(db) as connection:
        return connection.execute(sql).fetchall()


def test_external_worker_and_sigkilled_worker_change_nothing(tmp_path: Path) -> None:
    arguments = ("--variant", "no_critic", "--generations", "400", "--runs", "2", "--seed", "3")
    reference = tmp_path / "reference.db"
    assert run_coordinator(reference, *arguments, "--workers", "2").returncode == 0

    db, port = tmp_path / "disturbed.db", free_port()
    coordinator = start_coordinator(db, port, *arguments, "--workers", "0",
                                    log=tmp_path / "coordinator.log")
    workers = [start_worker(port, log=tmp_path / f"worker{i}.log") for i in range(2)]
    try:
        assert wait_for(lambda: count(db, "select count(*) from generations") >= 20, 120)
        status = subprocess.run(
            [sys.executable, "-m", "bfc.coordinator.cli", "status", "--connect",
             f"tcp/127.0.0.1:{port}"], capture_output=True, text=True, env=environment(),
            timeout=60,
        )
        assert status.returncode == 0 and "2 run(s)" in status.stdout, status.stderr
        workers[0].send_signal(signal.SIGKILL)
        workers[0].wait(10)
        assert coordinator.wait(300) == 0
        assert workers[1].wait(30) == 0  # told to stop when the runs were done
    finally:
        for process in [coordinator, *workers]:
            if process.poll() is None:
                process.kill()
    assert count(db, "select count(*) from events where kind = 'worker_lost'") >= 1
    assert generation_rows(db) == generation_rows(reference)


def test_unknown_variant_exits_non_zero_and_lists_valid_ones(tmp_path: Path) -> None:
    done = run_coordinator(tmp_path / "x.db", "--variant", "nope", "--generations", "2")
    assert done.returncode != 0
    assert "nope" in done.stderr and "no_critic" in done.stderr and "stepwise" in done.stderr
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
    done = run_coordinator(tmp_path / "x.db", *arguments)
    assert done.returncode != 0
    assert expected in done.stderr


def test_a_foreign_file_as_database_is_refused_and_left_intact(tmp_path: Path) -> None:
    db = tmp_path / "notes.db"
    db.write_bytes(b"these are my notes, not a database\n" * 50)
    before = db.read_bytes()
    done = run_coordinator(db, "--variant", "no_critic", "--generations", "2", "--workers", "0")
    assert done.returncode == 2
    assert "not an SQLite database" in done.stderr
    assert db.read_bytes() == before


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
