"""Scale-out with real processes over real Zenoh: one experiment computed by its first
coordinator and joined coordinator processes, every row in one database, bit-identical to a
single process whatever joins, dies, freezes or loses its link (docs/design.md §6).

A joined process that is to be thought lost announces a Zenoh session lease of 2 s
(:data:`SHORT_LEASE`, the knob of deploy/worker.json5) instead of the default 10 s, so the
first coordinator drops it 2 s after it freezes or its link goes, not 10: the tests wait for
that (the ``member_lost`` event of that process), never for a fixed time."""

from __future__ import annotations

import json
import os
import shutil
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
    start_coordinator,
    start_in_process,
    start_worker,
    wait_for,
)

pytestmark = [pytest.mark.integration, pytest.mark.slow]

SWEEP = ("--variant", "stepwise,no_critic", "--runs", "2", "--generations", "200",
         "--evaluation-episodes", "3")
#: the first coordinator computes one run at a time on one thread, so the joined ones get work
FIRST = ("--workers", "1", "--apply-threads", "1", "--max-active-runs", "1",
         "--checkpoint-seconds", "1")
RUNS = 4
GENERATIONS = 200
#: the session lease (ms) a joined process to be lost announces: the first coordinator drops
#: it this long after it stops answering (Zenoh's default is 10 s)
SHORT_LEASE = 2000


def computed_alone(db: Path, sweep: tuple[str, ...]) -> tuple[list, list]:
    """The sweep's rows and evaluations from one coordinator alone (in this process: a
    reference is not about processes)."""
    code, stderr = start_in_process(db, *sweep, "--workers", "2")
    assert code == 0, stderr
    return generation_rows(db), evaluations(db)


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> tuple[list, list]:
    return computed_alone(tmp_path_factory.mktemp("reference") / "reference.db", SWEEP)


@pytest.fixture(scope="module")
def short_lease(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("zenoh") / "short-lease.json5"
    path.write_text(json.dumps({"transport": {"link": {"tx": {"lease": SHORT_LEASE}}}}))
    return path


def evaluations(db: Path) -> list[tuple]:
    return query(db, "select runs.variant, runs.seed, e.episodes, e.mean_return, e.sd_return "
                     "from evaluations e join runs on runs.id = e.run_id order by 1, 2")


def join_command(port: int, host: str = "127.0.0.1", *arguments: str) -> list[str]:
    return [sys.executable, "-m", "bfc.coordinator.app", "join", "--connect",
            f"tcp/{host}:{port}", "--workers", "1", "--apply-threads", "1",
            "--max-active-runs", "1", "--checkpoint-seconds", "1", "--quiet", *arguments]


def start_join(port: int, log: Path, prefix: list[str] | None = None,
               host: str = "127.0.0.1", *arguments: str) -> subprocess.Popen:
    return subprocess.Popen([*(prefix or []), *join_command(port, host, *arguments)],
                            stdout=open(log, "wb"), stderr=subprocess.STDOUT,
                            env=environment(), stdin=subprocess.DEVNULL)


def member_of(pid: int) -> tuple[str, str]:
    """LIKE patterns of the member id of the joined process with this pid: HOST-PID, or
    HOST-PID-RANDOM when that name was taken (member_trust.Members.join)."""
    return f"%-{pid}", f"%-{pid}-%"


def leased_to(db: Path, pid: int) -> int:
    """Runs leased to the joined process with this pid (its member id holds the pid)."""
    return count(db, "select count(*) from events where kind = 'run_leased' "
                     "and (worker_id like ? or worker_id like ?)", member_of(pid))


def query(db: Path, sql: str) -> list[tuple]:
    import sqlite3

    with sqlite3.connect(db) as connection:
        return connection.execute(sql).fetchall()


def lost(db: Path, pid: int | None = None) -> int:
    """``member_lost`` events (of the joined process with this pid)."""
    if pid is None:
        return count(db, "select count(*) from events where kind = 'member_lost'")
    return count(db, "select count(*) from events where kind = 'member_lost' "
                     "and (worker_id like ? or worker_id like ?)", member_of(pid))


def holds_a_running_run(db: Path, pid: int) -> bool:
    """The joined process with this pid holds a run that is still running and has been
    checkpointed (so losing it means computing generations again)."""
    return count(db, "select count(*) from events e join runs r on r.id = e.run_id "
                     "join checkpoints c on c.run_id = r.id where e.kind = 'run_leased' "
                     "and (e.worker_id like ? or e.worker_id like ?) and r.status = 'running'",
                 member_of(pid)) >= 1


def assert_complete_and_identical(db: Path, reference: tuple[list, list], runs: int = RUNS,
                                  generations: int = GENERATIONS) -> None:
    assert count(db, "select count(*) from runs where status = 'completed'") == runs
    assert count(db, "select count(*) from generations") == runs * generations
    assert count(db, "select count(*) from events where kind = 'row_mismatch'") == 0
    assert generation_rows(db) == reference[0]
    assert evaluations(db) == reference[1]


def finish(process: subprocess.Popen, log: Path, timeout: float = 240) -> None:
    assert process.wait(timeout=timeout) == 0, log.read_text()[-3000:]


def stop(*processes: subprocess.Popen) -> None:
    for process in processes:
        if process.poll() is None:
            process.send_signal(signal.SIGCONT)
            process.kill()
        process.wait(10)


def test_a_spawned_and_a_started_joined_process_give_the_rows_of_one(
        tmp_path: Path, reference) -> None:
    """``start --procs 2`` spawns one joined process itself, and one more is started with
    ``join``: every row is as one process computes it, the joined process started here gets
    runs and, once the experiment is finished, exits by itself."""
    db, port = tmp_path / "joined.db", free_port()
    log = tmp_path / "first.log"
    first = start_coordinator(db, port, *SWEEP, *FIRST, "--procs", "2", log=log)
    joined = start_join(port, tmp_path / "join.log")
    try:
        finish(first, log)
        assert joined.wait(timeout=30) == 0  # it sees the experiment finished
    finally:
        stop(first, joined)
    assert_complete_and_identical(db, reference)
    assert leased_to(db, joined.pid) >= 1
    members = query(db, "select distinct worker_id from events where kind = 'member_joined'")
    assert len(members) == 2  # the one --procs 2 spawned, and the one started here
    assert sum(member.endswith(f"-{joined.pid}") or f"-{joined.pid}-" in member
               for (member,) in members) == 1


#: two runs of a few generations: one for the first coordinator, one for the joined process
SMALL = ("--variant", "stepwise,no_critic", "--generations", "20", "--evaluation-episodes", "3")


def test_a_bfc_worker_serves_the_joined_processes_too(tmp_path: Path) -> None:
    """No process rolls out itself (--workers 0): one bfc-worker must serve both the first
    coordinator and the joined process, or the joined one's run never advances. The worker
    starts once each holds a run (the first holds one at a time)."""
    reference = computed_alone(tmp_path / "reference.db", SMALL)
    db, port = tmp_path / "worker.db", free_port()
    log = tmp_path / "first.log"
    first = start_coordinator(db, port, *SMALL, "--workers", "0", "--apply-threads", "1",
                              "--max-active-runs", "1", log=log)
    joined = start_join(port, tmp_path / "join.log", None, "127.0.0.1",
                        "--workers", "0")  # the last --workers wins
    processes = [first, joined]
    try:
        assert wait_for(lambda: leased_to(db, joined.pid) >= 1, 120)
        assert count(db, "select count(*) from generations") == 0  # nobody rolls out yet
        processes.append(start_worker(port, log=tmp_path / "worker.log"))
        finish(first, log)
    finally:
        stop(*processes)
    assert_complete_and_identical(db, reference, runs=2, generations=20)
    assert leased_to(db, joined.pid) >= 1


def test_a_killed_and_a_frozen_joined_process_lose_nothing(
        tmp_path: Path, reference, short_lease: Path) -> None:
    """Two faults in one experiment. SIGKILL: its connection closes and its lease goes at
    once. SIGSTOP for longer than the session lease it announces: it is thought lost and its
    runs are leased again; woken up, it goes on, and what it still reports of them is
    refused (the rows are one process's, none twice, no row_mismatch). Whether it reaches
    the first coordinator again before the experiment ends is a race, so not checked."""
    db, port = tmp_path / "faults.db", free_port()
    log = tmp_path / "first.log"
    first = start_coordinator(db, port, *SWEEP, *FIRST, log=log)
    killed = start_join(port, tmp_path / "killed.log")
    frozen_log = tmp_path / "frozen.log"
    frozen = start_join(port, frozen_log, None, "127.0.0.1",
                        "--zenoh-config", str(short_lease))
    other = start_join(port, tmp_path / "other.log")
    try:
        assert wait_for(lambda: holds_a_running_run(db, killed.pid)
                        and holds_a_running_run(db, frozen.pid), 120)
        assert lost(db) == 0  # nobody was lost before the faults
        killed.kill()
        frozen.send_signal(signal.SIGSTOP)
        assert wait_for(lambda: lost(db, killed.pid) >= 1 and lost(db, frozen.pid) >= 1, 60)
        frozen.send_signal(signal.SIGCONT)
        finish(first, log)
        assert frozen.poll() in (None, 0), frozen_log.read_text()[-3000:]  # it went on
    finally:
        stop(first, killed, frozen, other)
    assert_complete_and_identical(db, reference)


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


def test_a_joined_process_in_a_namespace_survives_a_link_cut_until_it_is_thought_lost(
        tmp_path: Path, reference, namespace: str, short_lease: Path) -> None:
    """The link to a joined process in another network namespace goes down while it holds a
    checkpointed run, and comes back once the first coordinator has dropped the process
    (its ``member_lost`` event); the run is computed again and every row is as one process
    computes them."""
    db, port = tmp_path / "cut.db", free_port()
    log = tmp_path / "first.log"
    command = [sys.executable, "-m", "bfc.coordinator.app", "start", "--db", str(db),
               "--listen", f"tcp/10.77.0.1:{port}", "--quiet", *SWEEP, *FIRST]
    first = subprocess.Popen(command, stdout=open(log, "wb"), stderr=subprocess.STDOUT,
                             env=environment(), stdin=subprocess.DEVNULL)
    remote_log = tmp_path / "remote.log"
    remote = start_join(port, remote_log, ["ip", "netns", "exec", namespace],
                        "10.77.0.1", "--zenoh-config", str(short_lease))
    try:
        # `ip netns exec` execs the join command, so the member id holds remote.pid.
        assert wait_for(lambda: holds_a_running_run(db, remote.pid), 120)
        assert lost(db) == 0
        _ip("link", "set", "bfc-h0", "down")
        try:
            assert wait_for(lambda: lost(db, remote.pid) >= 1, 60)
        finally:
            _ip("link", "set", "bfc-h0", "up")
        finish(first, log)
        assert remote.poll() in (None, 0), remote_log.read_text()[-3000:]  # it went on
    finally:
        stop(first, remote)
    assert_complete_and_identical(db, reference)
