"""Scale-out with real processes over real Zenoh: one experiment computed by its first
coordinator and joined coordinator processes, every row in one database, bit-identical to a
single process whatever joins, dies, freezes or loses its link (DESIGN 7)."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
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

SWEEP = ("--variant", "stepwise,no_critic", "--runs", "2", "--generations", "200",
         "--evaluation-episodes", "3")
#: the first coordinator computes one run at a time on one thread, so the joined ones get work
FIRST = ("--workers", "1", "--apply-threads", "1", "--max-active-runs", "1",
         "--checkpoint-seconds", "1")
RUNS = 4
GENERATIONS = 200


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> tuple[list, list]:
    db = tmp_path_factory.mktemp("reference") / "reference.db"
    done = run_coordinator(db, *SWEEP)
    assert done.returncode == 0, done.stderr
    return generation_rows(db), evaluations(db)


def evaluations(db: Path) -> list[tuple]:
    import sqlite3

    with sqlite3.connect(db) as connection:
        return connection.execute(
            "select runs.variant, runs.seed, e.episodes, e.mean_return, e.sd_return "
            "from evaluations e join runs on runs.id = e.run_id order by 1, 2").fetchall()


def join_command(port: int, host: str = "127.0.0.1", *arguments: str) -> list[str]:
    return [sys.executable, "-m", "bfc.coordinator.cli", "join", "--connect",
            f"tcp/{host}:{port}", "--workers", "1", "--apply-threads", "1",
            "--max-active-runs", "1", "--checkpoint-seconds", "1", "--quiet", *arguments]


def start_join(port: int, log: Path, prefix: list[str] | None = None,
               host: str = "127.0.0.1") -> subprocess.Popen:
    return subprocess.Popen([*(prefix or []), *join_command(port, host)],
                            stdout=open(log, "wb"), stderr=subprocess.STDOUT,
                            env=environment(), stdin=subprocess.DEVNULL)


def leased_to(db: Path, pid: int) -> int:
    """Runs leased to the joined process with this pid (its member id holds the pid)."""
    return count(db, "select count(*) from events where kind = 'run_leased' "
                     "and worker_id like ?", (f"%-{pid}-%",))


def holds_a_running_run(db: Path, pid: int) -> bool:
    """The joined process with this pid holds a run that is still running and has been
    checkpointed (so losing it means computing generations again)."""
    return count(db, "select count(*) from events e join runs r on r.id = e.run_id "
                     "join checkpoints c on c.run_id = r.id where e.kind = 'run_leased' "
                     "and e.worker_id like ? and r.status = 'running'", (f"%-{pid}-%",)) >= 1


def assert_complete_and_identical(db: Path, reference: tuple[list, list]) -> None:
    assert count(db, "select count(*) from runs where status = 'completed'") == RUNS
    assert count(db, "select count(*) from generations") == RUNS * GENERATIONS
    assert count(db, "select count(*) from events where kind = 'row_mismatch'") == 0
    assert generation_rows(db) == reference[0]
    assert evaluations(db) == reference[1]


def finish(process: subprocess.Popen, log: Path, timeout: float = 240) -> None:
    assert process.wait(timeout=timeout) == 0, log.read_text()[-3000:]


def test_two_joined_processes_give_the_rows_of_one(tmp_path: Path, reference) -> None:
    db, port = tmp_path / "joined.db", free_port()
    log = tmp_path / "first.log"
    first = start_coordinator(db, port, *SWEEP, *FIRST, log=log)
    joined = [start_join(port, tmp_path / f"join{k}.log") for k in range(2)]
    try:
        finish(first, log)
        for process in joined:  # they see the experiment finished and exit by themselves
            assert process.wait(timeout=30) == 0
    finally:
        for process in (first, *joined):
            process.kill()
    assert_complete_and_identical(db, reference)
    assert all(leased_to(db, process.pid) >= 1 for process in joined)


def test_a_bfc_worker_serves_the_joined_processes_too(tmp_path: Path, reference) -> None:
    """No process rolls out itself (--workers 0): one bfc-worker must serve both the first
    coordinator and the joined process, or the joined one's runs never advance."""
    db, port = tmp_path / "worker.db", free_port()
    log = tmp_path / "first.log"
    first = start_coordinator(db, port, *SWEEP, "--workers", "0", "--apply-threads", "1",
                              "--max-active-runs", "1", log=log)
    joined = subprocess.Popen([*join_command(port), "--workers", "0"],  # the last wins
                              stdout=open(tmp_path / "join.log", "wb"),
                              stderr=subprocess.STDOUT, env=environment(),
                              stdin=subprocess.DEVNULL)
    worker = start_worker(port, log=tmp_path / "worker.log")
    try:
        finish(first, log)
    finally:
        for process in (first, joined, worker):
            process.kill()
    assert_complete_and_identical(db, reference)
    assert leased_to(db, joined.pid) >= 1


def test_procs_spawns_joined_processes(tmp_path: Path, reference) -> None:
    db = tmp_path / "procs.db"
    done = run_coordinator(db, *SWEEP, *FIRST, "--procs", "3")
    assert done.returncode == 0, done.stderr
    assert_complete_and_identical(db, reference)
    assert count(db, "select count(distinct worker_id) from events "
                     "where kind = 'member_joined'") == 2


@pytest.mark.parametrize("fault", ["sigkill", "sigstop"])
def test_a_lost_joined_process_loses_nothing(tmp_path: Path, reference, fault: str) -> None:
    """SIGKILL: the lease goes at once. SIGSTOP for longer than Zenoh's 10 s session lease:
    the process is thought lost, its runs are leased again, and when it wakes up its reports
    are refused."""
    db, port = tmp_path / f"{fault}.db", free_port()
    log = tmp_path / "first.log"
    first = start_coordinator(db, port, *SWEEP, *FIRST, log=log)
    victim = start_join(port, tmp_path / "victim.log")
    other = start_join(port, tmp_path / "other.log")
    try:
        assert wait_for(lambda: holds_a_running_run(db, victim.pid), 120)
        if fault == "sigkill":
            victim.kill()
        else:
            victim.send_signal(signal.SIGSTOP)
            assert wait_for(lambda: count(db, "select count(*) from events where "
                                              "kind = 'member_lost'") >= 1, 40)
            victim.send_signal(signal.SIGCONT)
        finish(first, log)
    finally:
        for process in (first, victim, other):
            if process.poll() is None:
                process.send_signal(signal.SIGCONT)
                process.kill()
    assert_complete_and_identical(db, reference)
    assert count(db, "select count(*) from events where kind = 'member_lost'") >= 1


NAMESPACE = "bfc-test-m1"


def _ip(*arguments: str) -> None:
    subprocess.run(["ip", *arguments], check=True, capture_output=True)


@pytest.fixture
def namespace():
    """A network namespace reached over a veth pair (10.77.0.1 here, 10.77.0.2 there)."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("needs root and iproute2 to make a network namespace")
    subprocess.run(["ip", "netns", "del", NAMESPACE], capture_output=True)
    subprocess.run(["ip", "link", "del", "bfc-h0"], capture_output=True)
    try:
        _ip("netns", "add", NAMESPACE)
    except subprocess.CalledProcessError:
        pytest.skip("cannot make a network namespace here")
    _ip("link", "add", "bfc-h0", "type", "veth", "peer", "name", "bfc-m0")
    _ip("link", "set", "bfc-m0", "netns", NAMESPACE)
    _ip("addr", "add", "10.77.0.1/30", "dev", "bfc-h0")
    _ip("link", "set", "bfc-h0", "up")
    _ip("netns", "exec", NAMESPACE, "ip", "addr", "add", "10.77.0.2/30", "dev", "bfc-m0")
    _ip("netns", "exec", NAMESPACE, "ip", "link", "set", "bfc-m0", "up")
    _ip("netns", "exec", NAMESPACE, "ip", "link", "set", "lo", "up")
    yield NAMESPACE
    subprocess.run(["ip", "link", "del", "bfc-h0"], capture_output=True)
    subprocess.run(["ip", "netns", "del", NAMESPACE], capture_output=True)


def test_a_joined_process_in_a_namespace_survives_a_30_second_link_cut(
        tmp_path: Path, reference, namespace: str) -> None:
    db, port = tmp_path / "cut.db", free_port()
    log = tmp_path / "first.log"
    command = [sys.executable, "-m", "bfc.coordinator.cli", "start", "--db", str(db),
               "--listen", f"tcp/10.77.0.1:{port}", "--quiet", *SWEEP, *FIRST]
    first = subprocess.Popen(command, stdout=open(log, "wb"), stderr=subprocess.STDOUT,
                             env=environment(), stdin=subprocess.DEVNULL)
    remote = start_join(port, tmp_path / "remote.log", ["ip", "netns", "exec", namespace],
                        host="10.77.0.1")
    try:
        assert wait_for(lambda: count(db, "select count(*) from events where kind = "
                                          "'run_leased' and worker_id is not null") >= 1, 120)
        time.sleep(1.5)
        _ip("link", "set", "bfc-h0", "down")
        time.sleep(30)
        _ip("link", "set", "bfc-h0", "up")
        finish(first, log)
    finally:
        for process in (first, remote):
            process.kill()
    assert_complete_and_identical(db, reference)
    assert count(db, "select count(*) from events where kind = 'member_lost'") >= 1
