"""Issue 15, items 1, 3, 4: what the coordinator leaves in the database (real processes)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.support.processes import count, environment, free_port, run_coordinator, wait_for

TINY = ("--variant", "no_critic", "--generations", "3", "--evaluation-episodes", "2",
        "--workers", "1")


@pytest.mark.integration
def test_rerunning_skips_a_completed_run_and_again_forces_one(tmp_path: Path) -> None:
    db = tmp_path / "r.db"
    assert run_coordinator(db, *TINY).returncode == 0
    again = run_coordinator(db, *TINY)
    assert again.returncode == 0 and "already completed" in again.stderr
    assert "--again" in again.stderr
    assert count(db, "select count(*) from runs") == 1
    forced = run_coordinator(db, *TINY, "--again")
    assert forced.returncode == 0 and count(db, "select count(*) from runs") == 2


@pytest.mark.integration
def test_a_port_clash_leaves_no_phantom_run(tmp_path: Path) -> None:
    db = tmp_path / "r.db"
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        port = held.getsockname()[1]
        done = subprocess.run(
            [sys.executable, "-m", "bfc.coordinator.cli", "start", "--db", str(db), "--listen",
             f"tcp/127.0.0.1:{port}", "--quiet", *TINY],
            capture_output=True, text=True, timeout=120, env=environment(),
            stdin=subprocess.DEVNULL)
    assert done.returncode == 2 and "cannot listen" in done.stderr and ".rs:" not in done.stderr
    assert count(db, "select count(*) from runs") == 0


@pytest.mark.integration
def test_ctrl_c_while_kernels_compile_marks_the_run_interrupted(tmp_path: Path) -> None:
    db = tmp_path / "r.db"
    env = environment() | {"NUMBA_CACHE_DIR": str(tmp_path / "cold-cache")}  # a cold start
    process = subprocess.Popen(
        [sys.executable, "-m", "bfc.coordinator.cli", "start", "--db", str(db), "--listen",
         f"tcp/127.0.0.1:{free_port()}", "--variant", "bidi_ens_td_lambda", "--generations",
         "3", "--workers", "1"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
        stdin=subprocess.DEVNULL)
    try:
        assert wait_for(lambda: count(db, "select count(*) from runs") == 1, 120)
        time.sleep(3)  # into the cold compile (about 30 s)
        os.kill(process.pid, signal.SIGINT)
        _, stderr = process.communicate(timeout=120)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 130, stderr
    assert "bfc-coordinator resume" in stderr
    assert count(db, "select count(*) from runs where status = 'interrupted'") == 1
