"""Issue 15, items 1, 3, 4: what the coordinator leaves in the database.

Rerunning is the command's planning, run in this process (tests.support.processes's
start_in_process: the command's own code, a real Zenoh session); a port clash and a Ctrl-C
during a cold compile are about the process (its exit, its stderr past Python), so those start
one."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from tests.support.processes import count, environment, free_port, start_in_process, wait_for

pytestmark = pytest.mark.integration  # each starts a coordinator process, or git for its version

TINY = ("--variant", "no_critic", "--generations", "3", "--evaluation-episodes", "2",
        "--workers", "1")


@pytest.mark.slow
def test_rerunning_skips_a_completed_run_and_again_forces_one(tmp_path: Path) -> None:
    db = tmp_path / "r.db"
    code, stderr = start_in_process(db, *TINY)
    assert code == 0, stderr
    code, stderr = start_in_process(db, *TINY)
    assert code == 0 and "already completed" in stderr, stderr
    assert "--again" in stderr
    assert count(db, "select count(*) from runs") == 1
    code, stderr = start_in_process(db, *TINY, "--again")
    assert code == 0 and count(db, "select count(*) from runs") == 2, stderr


def test_a_port_clash_leaves_no_phantom_run(tmp_path: Path) -> None:
    db = tmp_path / "r.db"
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        port = held.getsockname()[1]
        done = subprocess.run(
            [sys.executable, "-m", "bfc.coordinator.app", "start", "--db", str(db), "--listen",
             f"tcp/127.0.0.1:{port}", "--quiet", *TINY],
            capture_output=True, text=True, timeout=120, env=environment(),
            stdin=subprocess.DEVNULL)
    assert done.returncode == 2 and "cannot listen" in done.stderr and ".rs:" not in done.stderr
    assert count(db, "select count(*) from runs") == 0


@pytest.mark.slow
def test_ctrl_c_while_kernels_compile_marks_the_run_interrupted(tmp_path: Path) -> None:
    db, cold = tmp_path / "r.db", tmp_path / "cold-cache"
    env = environment() | {"NUMBA_CACHE_DIR": str(cold)}  # a cold start: 30 s of compiling
    process = subprocess.Popen(
        [sys.executable, "-m", "bfc.coordinator.app", "start", "--db", str(db), "--listen",
         f"tcp/127.0.0.1:{free_port()}", "--variant", "bidi_ens_td_lambda", "--generations",
         "3", "--workers", "1"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
        stdin=subprocess.DEVNULL)
    try:
        assert wait_for(lambda: count(db, "select count(*) from runs") == 1, 120)
        # the first kernel written to the cold cache: the compile is under way
        assert wait_for(lambda: any(cold.rglob("*.nbi")), 120)
        os.kill(process.pid, signal.SIGINT)
        _, stderr = process.communicate(timeout=120)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 130, stderr
    assert "bfc-coordinator resume" in stderr
    assert count(db, "select count(*) from runs where status = 'interrupted'") == 1
