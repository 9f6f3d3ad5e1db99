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
from bfc.coordinator.critics import variant_names
from bfc.coordinator.records import RunConfig
from bfc.coordinator.run import Run
from bfc.coordinator.store import checkpoint
from tests.support.processes import (
    coordinator_command,
    count,
    environment,
    free_port,
    generation_rows,
    run_coordinator,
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


ARGUMENTS = ("--variant", "stepwise,bidi_ens_td_lambda", "--generations", "300", "--runs", "1",
             "--seed", "5", "--checkpoint-seconds", "1")


@pytest.mark.integration
@pytest.mark.parametrize("how", ["sigkill", "sigint"])
def test_stopped_and_resumed_sweep_equals_an_uninterrupted_one(tmp_path: Path, how: str) -> None:
    reference = tmp_path / "reference.db"
    assert run_coordinator(reference, *ARGUMENTS, "--workers", "2").returncode == 0

    db = tmp_path / "stopped.db"
    stopped_log = (tmp_path / "stopped.log").open("w")
    process = subprocess.Popen(
        coordinator_command(db, free_port(), *ARGUMENTS, "--workers", "2"),
        env=environment(), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
        stderr=stopped_log, start_new_session=True,
    )
    try:
        assert wait_for(lambda: count(db, "select count(*) from checkpoints") >= 2
                        and count(db, "select count(*) from generations") >= 100, 240)
        if how == "sigkill":
            os.killpg(process.pid, signal.SIGKILL)  # the coordinator and its local workers
            process.wait(10)
        else:
            process.send_signal(signal.SIGINT)
            assert process.wait(60) == 130
            assert count(db, "select count(*) from runs where status = 'interrupted'") >= 1
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
    assert count(db, "select count(*) from generations") < 600

    stopped_log.close()
    try:
        resumed = subprocess.run(
            [sys.executable, "-m", "bfc.coordinator.cli", "resume", "--db", str(db), "--listen",
             f"tcp/127.0.0.1:{free_port()}", "--workers", "2", "--quiet"],
            capture_output=True, text=True, timeout=300, env=environment(),
            stdin=subprocess.DEVNULL,
        )
    except subprocess.TimeoutExpired as error:  # say what both coordinators logged
        stderr = error.stderr.decode(errors="replace") if error.stderr else ""
        stopped = (tmp_path / "stopped.log").read_text(errors="replace")
        pytest.fail(f"resume did not finish in 300 s.\n--- stopped coordinator (tail):\n"
                    f"{stopped[-3000:]}\n--- resumed coordinator:\n{stderr[:6000]}\n...\n"
                    f"{stderr[-3000:]}")
    assert resumed.returncode == 0, resumed.stderr
    assert count(db, "select count(*) from runs where status = 'completed'") == 2
    assert generation_rows(db) == generation_rows(reference)
    assert count(db, "select count(*) from evaluations") == 2


def test_resume_with_nothing_to_do_says_so(tmp_path: Path) -> None:
    db = tmp_path / "done.db"
    assert run_coordinator(db, "--variant", "no_critic", "--generations", "3",
                           "--workers", "1").returncode == 0
    done = subprocess.run(
        [sys.executable, "-m", "bfc.coordinator.cli", "resume", "--db", str(db), "--quiet"],
        capture_output=True, text=True, timeout=60, env=environment())
    assert done.returncode == 0 and "nothing to resume" in done.stderr


def test_checkpoints_come_due_spread_over_the_interval() -> None:
    clocks = checkpoint.staggered_clocks([7, 3, 5, 9], interval=100.0, now=1000.0)
    due = {run_id: clock + 100.0 for run_id, clock in clocks.items()}
    assert due == {3: 1025.0, 5: 1050.0, 7: 1075.0, 9: 1100.0}
    assert checkpoint.staggered_clocks([1], 300.0, 50.0) == {1: 50.0}
