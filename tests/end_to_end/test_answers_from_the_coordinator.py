"""``bfc-coordinator status`` and a joined process's discovery take the first coordinator's
answers only: a peer that reaches its port (tests/support/hostile.py's Peer, a real Zenoh
client) and answers on its status key, for the same experiment and another, or declares
coordinator tokens of its own, changes neither what status prints nor the experiment found.

The coordinator is a real process with ``--workers 0`` (no local rollout threads, and no
worker connects): it serves its experiment, computing nothing, until it is stopped."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator

import pytest
import zenoh

from bfc.common import protocol, zenoh_sessions
from bfc.common.errors import ConfigurationError
from bfc.coordinator.service.member_zenoh_edge import find_experiment, member_session
from tests.support.hostile import Peer
from tests.support.processes import environment, free_port, start_coordinator

pytestmark = pytest.mark.integration

FAKE_EXPERIMENT = "e0fake00000"


def fake_status(experiment: str) -> bytes:
    """A well-formed status answer that is not the coordinator's: 3 runs, 99 workers."""
    return protocol.pack(experiment, "status", workers=99, local_threads=0,
                         runs=[[run_id, 7, 7, "stepwise", 40 + run_id] for run_id in (1, 2, 3)],
                         members=[])


@pytest.fixture(scope="module")
def attacked(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, str]]:
    """(the coordinator's endpoint, its experiment), with a peer answering a fake status on
    its status key and on another experiment's, and declaring coordinator tokens of both."""
    folder = tmp_path_factory.mktemp("answers")
    port = free_port()
    log = folder / "coordinator.log"
    coordinator = start_coordinator(folder / "r.db", port, "--variant", "no_critic",
                                    "--runs", "1", "--generations", "5", "--workers", "0",
                                    log=log)
    peer = None
    try:
        peer = Peer(port)
        experiment = peer.find_experiment(timeout=120)  # before its own tokens: the real one
        assert coordinator.poll() is None, log.read_text()
        queryables = [
            peer.session.declare_queryable(
                protocol.key_status(name),
                lambda query, name=name: query.reply(protocol.key_status(name),
                                                     fake_status(name)))
            for name in (experiment, FAKE_EXPERIMENT)]
        peer.tokens += [peer.session.liveliness().declare_token(protocol.key_coordinator(name))
                        for name in (experiment, FAKE_EXPERIMENT)]
        yield f"tcp/127.0.0.1:{port}", experiment
        for queryable in queryables:
            queryable.undeclare()
    finally:
        if peer is not None:
            peer.close()
        coordinator.kill()
        coordinator.wait(10)


def status(connect: str) -> subprocess.CompletedProcess:
    """``bfc-coordinator status --connect CONNECT``, a process of its own."""
    return subprocess.run(
        [sys.executable, "-m", "bfc.coordinator.app", "status", "--connect", connect,
         "--timeout", "2"],
        capture_output=True, text=True, timeout=60, env=environment(), stdin=subprocess.DEVNULL)


def test_status_prints_the_coordinators_answer_and_says_it_ignored_the_others(
        attacked: tuple[str, str]) -> None:
    connect, experiment = attacked
    result = status(connect)
    assert result.returncode == 0, result.stderr
    headlines = [line for line in result.stdout.splitlines() if line.startswith("experiment ")]
    assert headlines == [f"experiment {experiment}: 1 run(s), 0/5 generations, "
                         "0 local and 0 remote worker(s)"], result.stdout
    # (the fake's figures are 99s; the real experiment's random id may hold "99" too)
    assert "99" not in result.stdout.replace(experiment, "") and \
        FAKE_EXPERIMENT not in result.stdout
    assert result.stderr.strip().splitlines() == [
        f"ignored 2 answer(s) from other sessions, not the coordinator at {connect}"]


def test_discovery_picks_the_coordinators_experiment_despite_fake_tokens_and_answers(
        attacked: tuple[str, str]) -> None:
    connect, experiment = attacked
    session = member_session(connect)
    try:
        tokens = {str(reply.ok.key_expr)
                  for reply in session.liveliness().get(protocol.COORDINATOR_DISCOVERY_KEY,
                                                        timeout=1.0)
                  if reply.ok is not None}
        # the tokens alone would say two experiments
        assert tokens == {protocol.key_coordinator(experiment),
                          protocol.key_coordinator(FAKE_EXPERIMENT)}
        assert find_experiment(session, connect, timeout=10.0) == experiment
    finally:
        session.close()


@pytest.fixture
def silent() -> Iterator[str]:
    """An endpoint whose listening session does not answer status (a Zenoh peer of this
    process: the first coordinator as ``status`` and ``join`` see it, before it serves), and
    another session that does, for another experiment, and declares its coordinator token."""
    port = free_port()
    listening = zenoh.open(zenoh_sessions.session_config("peer", f"tcp/127.0.0.1:{port}"))
    peer = Peer(port)
    try:
        queryable = peer.session.declare_queryable(
            protocol.key_status(FAKE_EXPERIMENT),
            lambda query: query.reply(protocol.key_status(FAKE_EXPERIMENT),
                                      fake_status(FAKE_EXPERIMENT)))
        peer.tokens.append(peer.session.liveliness().declare_token(
            protocol.key_coordinator(FAKE_EXPERIMENT)))
        yield f"tcp/127.0.0.1:{port}"
        queryable.undeclare()
    finally:
        peer.close()
        listening.close()


def test_status_without_the_coordinators_answer_fails_as_before(silent: str) -> None:
    """``status`` prints nothing of the other session's answer, says it ignored it, and fails
    as when nobody answers."""
    result = status(silent)
    assert result.returncode == 2 and result.stdout == ""
    assert result.stderr.strip().splitlines() == [
        f"ignored 1 answer(s) from other sessions, not the coordinator at {silent}",
        f"error: no coordinator answered at {silent}"]


def test_discovery_without_the_coordinators_answer_finds_no_experiment(silent: str) -> None:
    session = member_session(silent)
    try:
        with pytest.raises(ConfigurationError,
                           match=f"no coordinator serves an experiment at {silent}"):
            find_experiment(session, silent, timeout=1.0)
    finally:
        session.close()
