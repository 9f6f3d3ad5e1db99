"""Resume is exact: a run stopped (cleanly or by SIGKILL) and resumed ends with the same rows
as a run that was never stopped."""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from bfc.common.domain import rollout
from bfc.coordinator import run_checkpoints as checkpoint
from bfc.coordinator.critics import variant_names
from bfc.coordinator.run import Run
from bfc.coordinator.run_records import RunConfig
from tests.support.processes import (
    coordinator_command,
    coordinator_in_process,
    count,
    environment,
    free_port,
    generation_rows,
    start_in_process,
    wait_for,
)


def drive(run: Run, until_step: int) -> list[dict]:
    rows = []
    while not run.finished and run.step < until_step:
        batch = run.next_batch()
        record = run.apply(rollout(batch.move_populations, batch.target_populations,
                                   batch.move_members, batch.target_members, batch.seeds,
                                   batch.sensing))
        if record is not None:
            rows.append(dataclasses.replace(record, train_seconds=0.0))
    return rows


@pytest.mark.parametrize("variant", variant_names())
def test_checkpoint_round_trip_continues_identically(variant: str) -> None:
    config = RunConfig(variant, seed=11, sensing=0, generations=6, evaluation_episodes=3)
    uninterrupted = Run(1, config)
    expected = drive(uninterrupted, 10**9)
    first = Run(1, config)
    head = drive(first, 3)
    restored = checkpoint.load(1, config, checkpoint.dump(first))
    assert head + drive(restored, 10**9) == expected
    assert restored.evaluation == uninterrupted.evaluation


def test_a_checkpoint_of_another_config_is_refused() -> None:
    from bfc.common.errors import RunStateError

    blob = checkpoint.dump(Run(1, RunConfig("stepwise", 1, 0, 5)))
    with pytest.raises(RunStateError, match="another config"):
        checkpoint.load(1, RunConfig("stepwise", 2, 0, 5), blob)
    with pytest.raises(RunStateError, match="damaged"):
        checkpoint.load(1, RunConfig("stepwise", 1, 0, 5), b"\x00garbage")


#: a plain and a combined-ensemble critic (the largest checkpoint), 150 generations each
ARGUMENTS = ("--variant", "stepwise,bidi_ens_td_lambda", "--generations", "150", "--runs", "1",
             "--seed", "5")
TOTAL = 300


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The sweep never stopped (in this process, without checkpoints: the reference)."""
    db = tmp_path_factory.mktemp("reference") / "reference.db"
    code, stderr = start_in_process(db, *ARGUMENTS, "--workers", "2")
    assert code == 0, stderr
    assert len(generation_rows(db)) == TOTAL
    return db


def start_stoppable(db: Path, command: str, log: Path) -> subprocess.Popen:
    """``start`` (with the sweep's options) or ``resume`` of ``db`` as a process group, so a
    SIGKILL takes its rollout threads' process and all."""
    if command == "start":
        arguments = coordinator_command(db, free_port(), *ARGUMENTS, "--workers", "2",
                                        "--checkpoint-seconds", "1")
    else:
        arguments = [sys.executable, "-m", "bfc.coordinator.app", "resume", "--db", str(db),
                     "--listen", f"tcp/127.0.0.1:{free_port()}", "--workers", "2",
                     "--checkpoint-seconds", "1", "--quiet"]
    return subprocess.Popen(arguments, env=environment(), stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=log.open("w"),
                            start_new_session=True)


def rows(db: Path) -> int:
    return count(db, "select count(*) from generations")


def running_and_checkpointed(db: Path) -> int:
    """Runs still running with a checkpoint stored (a completed run's is deleted)."""
    return count(db, "select count(*) from checkpoints c join runs r on r.id = c.run_id "
                     "where r.status = 'running'")


@pytest.mark.integration
@pytest.mark.slow
def test_a_sweep_stopped_by_ctrl_c_then_killed_and_resumed_equals_an_uninterrupted_one(
        tmp_path: Path, uninterrupted: Path) -> None:
    """One sweep stopped both ways, each mid-run and after checkpoints: ``start`` stopped by
    SIGINT (exit code 130, its runs interrupted), then its ``resume`` killed by SIGKILL (the
    coordinator and its rollout threads, runs left running, the writer claim stale); a last
    ``resume`` completes it with every row and evaluation of a sweep never stopped."""
    db = tmp_path / "stopped.db"
    logs = [tmp_path / "started.log", tmp_path / "resumed.log"]
    started = start_stoppable(db, "start", logs[0])
    try:
        # Stopped mid-run once a running run is checkpointed (stepwise's may be over).
        assert wait_for(lambda: running_and_checkpointed(db) >= 1 and rows(db) >= 50, 240)
        started.send_signal(signal.SIGINT)
        assert started.wait(60) == 130, logs[0].read_text()[-3000:]
    finally:
        if started.poll() is None:
            os.killpg(started.pid, signal.SIGKILL)
    assert count(db, "select count(*) from runs where status = 'interrupted'") >= 1
    stopped_at = rows(db)
    assert stopped_at < TOTAL

    resumed = start_stoppable(db, "resume", logs[1])
    try:
        # Killed once it has stored rows and a checkpoint of its own.
        assert wait_for(lambda: rows(db) >= stopped_at + 30 and count(
            db, "select count(*) from checkpoints where created_at > (select max(time) "
                "from events where kind = 'resumed')") >= 1, 240)
        os.killpg(resumed.pid, signal.SIGKILL)
        resumed.wait(10)
    finally:
        if resumed.poll() is None:
            os.killpg(resumed.pid, signal.SIGKILL)
    killed_at = rows(db)
    assert killed_at < TOTAL
    assert count(db, "select count(*) from runs where status = 'running'") >= 1

    try:
        done = subprocess.run(
            [sys.executable, "-m", "bfc.coordinator.app", "resume", "--db", str(db), "--listen",
             f"tcp/127.0.0.1:{free_port()}", "--workers", "2", "--quiet"],
            capture_output=True, text=True, timeout=300, env=environment(),
            stdin=subprocess.DEVNULL,
        )
    except subprocess.TimeoutExpired as error:  # say what the coordinators logged
        stderr = error.stderr.decode(errors="replace") if error.stderr else ""
        before = "".join(f"--- {log.stem} coordinator (tail):\n{log.read_text()[-3000:]}\n"
                         for log in logs)
        pytest.fail(f"resume did not finish in 300 s.\n{before}--- the last resume:\n"
                    f"{stderr[:6000]}\n...\n{stderr[-3000:]}")
    assert done.returncode == 0, done.stderr
    assert "taking over" in done.stderr and "is not running" in done.stderr
    assert count(db, "select count(*) from runs where status = 'completed'") == 2
    assert generation_rows(db) == generation_rows(uninterrupted)
    evaluations = "select run_id, episodes, mean_return, sd_return from evaluations order by 1"
    assert query(db, evaluations) == query(uninterrupted, evaluations)
    assert count(db, "select count(*) from events where kind = 'row_mismatch'") == 0


def query(db: Path, sql: str) -> list[tuple]:
    import sqlite3

    with sqlite3.connect(db) as connection:
        return connection.execute(sql).fetchall()


def test_resume_with_nothing_to_do_says_so(tmp_path: Path) -> None:
    db = tmp_path / "done.db"
    code, stderr = start_in_process(db, "--variant", "no_critic", "--generations", "3",
                                    "--workers", "1")
    assert code == 0, stderr
    code, stderr = coordinator_in_process("resume", db)
    assert code == 0 and "nothing to resume" in stderr


def test_checkpoints_come_due_spread_over_the_interval() -> None:
    clocks = checkpoint.staggered_clocks([7, 3, 5, 9], interval=100.0, now=1000.0)
    due = {run_id: clock + 100.0 for run_id, clock in clocks.items()}
    assert due == {3: 1025.0, 5: 1050.0, 7: 1075.0, 9: 1100.0}
    assert checkpoint.staggered_clocks([1], 300.0, 50.0) == {1: 50.0}
