"""The contributor's check of the whole path, in a few seconds: a real coordinator process
hands two runs to a real ``bfc-worker`` process over Zenoh on loopback, is stopped with
Ctrl-C part way, and ``bfc-coordinator resume`` finishes them with local threads. The rows
in the SQLite file equal those of the same runs computed in this process, bit for bit.

This is the one real-process test of ``pytest -m "not slow"``; tests/end_to_end has the
thorough ones."""

from __future__ import annotations

import signal
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from bfc.common.domain import rollout
from bfc.coordinator.run import Run
from bfc.coordinator.run_records import RunConfig
from tests.support.processes import (
    count,
    environment,
    free_port,
    start_coordinator,
    start_worker,
    wait_for,
)

pytestmark = pytest.mark.integration

VARIANT, SEEDS, GENERATIONS, EPISODES = "stepwise", (5, 6), 150, 3


def in_process_rows() -> list[tuple]:
    """(seed, generation, score, critic_f) of every generation, computed here."""
    rows = []
    for seed in SEEDS:
        run = Run(1, RunConfig(VARIANT, seed=seed, sensing=0, generations=GENERATIONS,
                               evaluation_episodes=EPISODES))
        while not run.finished:
            batch = run.next_batch()
            record = run.apply(rollout(batch.move_populations, batch.target_populations,
                                       batch.move_members, batch.target_members,
                                       batch.seeds, batch.sensing))
            if record is not None:
                rows.append((seed, record.generation, record.score, record.mean_fitness,
                             record.best_fitness, record.critic_f))
    return rows


def stored_rows(db: Path) -> list[tuple]:
    connection = sqlite3.connect(db)
    try:
        return connection.execute(
            "select runs.seed, g.generation, g.score, g.mean_fitness, g.best_fitness, "
            "g.critic_f from generations g join runs on runs.id = g.run_id "
            "order by runs.seed, g.generation").fetchall()
    finally:
        connection.close()


def test_start_a_worker_ctrl_c_and_resume_give_the_in_process_rows(tmp_path: Path) -> None:
    db, port = tmp_path / "smoke.db", free_port()
    options = ("--variant", VARIANT, "--runs", str(len(SEEDS)), "--seed", str(SEEDS[0]),
               "--generations", str(GENERATIONS), "--evaluation-episodes", str(EPISODES))
    coordinator = start_coordinator(db, port, *options, "--workers", "0",
                                    log=tmp_path / "coordinator.log")
    worker = start_worker(port, log=tmp_path / "worker.log")
    try:
        assert wait_for(lambda: count(db, "select count(*) from generations") >= 20, 60), (
            (tmp_path / "coordinator.log").read_text())
        coordinator.send_signal(signal.SIGINT)
        assert coordinator.wait(60) == 130
    finally:
        for process in (coordinator, worker):
            if process.poll() is None:
                process.kill()
    stopped_at = count(db, "select count(*) from generations")
    assert count(db, "select count(*) from runs where status = 'interrupted'") == len(SEEDS)
    assert stopped_at < len(SEEDS) * GENERATIONS

    resumed = subprocess.run(
        [sys.executable, "-m", "bfc.coordinator.app", "resume", "--db", str(db), "--listen",
         f"tcp/127.0.0.1:{free_port()}", "--workers", "1", "--quiet"],
        capture_output=True, text=True, timeout=120, env=environment(),
        stdin=subprocess.DEVNULL)
    assert resumed.returncode == 0, resumed.stderr
    assert count(db, "select count(*) from runs where status = 'completed'") == len(SEEDS)
    assert count(db, "select count(*) from evaluations") == len(SEEDS)
    assert stored_rows(db) == in_process_rows()
