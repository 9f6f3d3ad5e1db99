"""Hostile and faulty peers against a live coordinator: none changes a row, fails a run or
freezes the experiment (issue 13). Each test is a real coordinator process, a real Zenoh
client playing the peer (tests/support/hostile.py) and, where the runs need one, a real
bfc-worker; each ends with rows bit-identical to the same runs computed in this process, with
no peer at all (tests.support.hostile.honest_rows).

The runs are short (100 generations): each attack shows within the first batches, and the
runs need only outlast it."""

from __future__ import annotations

import random
import sqlite3
import subprocess
import threading
import time
from pathlib import Path

import pytest

from bfc.common import protocol
from tests.support.hostile import Peer, connect, honest, honest_rows, random_token, zeros
from tests.support.processes import (
    coordinator_command,
    count,
    environment,
    free_port,
    generation_rows,
    start_worker,
    wait_for,
)

pytestmark = [pytest.mark.integration, pytest.mark.slow]

VARIANT, GENERATIONS = "bidi_ens_td_lambda", 100
RUNS = ("--variant", VARIANT, "--runs", "2", "--generations", str(GENERATIONS))


@pytest.fixture(scope="module")
def reference() -> list[tuple]:
    """The rows of RUNS (seeds 0 and 1) with no peer at all, computed in this process."""
    return honest_rows(VARIANT, (0, 1), GENERATIONS)


def start(tmp_path: Path, port: int, *arguments: str, env: dict | None = None
          ) -> subprocess.Popen:
    log = open(tmp_path / "coordinator.log", "wb")
    return subprocess.Popen(coordinator_command(tmp_path / "r.db", port, *RUNS, *arguments),
                            stdout=log, stderr=subprocess.STDOUT,
                            env=environment() | (env or {}), stdin=subprocess.DEVNULL)


def events(db: Path, kind: str) -> int:
    return count(db, "select count(*) from events where kind = ?", (kind,))


def attack_while_serving(tmp_path: Path, attack, *arguments: str, env: dict | None = None,
                         worker_when=None) -> Path:
    """Start a coordinator, run ``attack(peer)`` (or each of a tuple of attacks, each on its
    own thread, sharing the peer) against it until it exits, and start an honest bfc-worker
    once ``worker_when(db)`` holds (if given). Returns the DB."""
    attacks = attack if isinstance(attack, tuple) else (attack,)
    port = free_port()
    coordinator = start(tmp_path, port, *arguments, env=env)
    peer = Peer(port)
    worker = None
    try:
        peer.find_experiment()
        threads = [threading.Thread(target=each, args=(peer,), daemon=True)
                   for each in attacks]
        for thread in threads:
            thread.start()
        if worker_when is not None:
            assert wait_for(lambda: worker_when(tmp_path / "r.db"), 120), (
                tmp_path / "coordinator.log").read_text()
            worker = start_worker(port, log=tmp_path / "worker.log")
        assert coordinator.wait(240) == 0, (tmp_path / "coordinator.log").read_text()
        peer.stop.set()
        for thread in threads:
            thread.join(15)
    finally:
        for process in (coordinator, worker):
            if process is not None and process.poll() is None:
                process.kill()
        peer.stop.set()
        peer.close()
    return tmp_path / "r.db"


def statuses(db: Path) -> list[str]:
    with sqlite3.connect(db) as connection:
        return [row[0] for row in connection.execute("select status from runs order by id")]


def test_a_worker_returning_zero_trajectories_is_caught_and_changes_nothing(
        tmp_path: Path, reference: list[tuple]) -> None:
    seen = {"batches": 0, "refused": 0}

    def liar(peer: Peer) -> None:
        peer.declare_worker("liar")
        while not peer.stop.is_set():
            body = peer.ask("liar")
            if body is None:
                continue
            if body["type"] == "batch":
                seen["batches"] += 1
                episodes = body["seeds"]["shape"][0]
                peer.send(peer.result("liar", body["batch_id"], body["lease"], zeros(episodes)))
            elif body["type"] == "refused":
                seen["refused"] += 1
                time.sleep(0.2)

    db = attack_while_serving(tmp_path, liar, "--workers", "1")
    assert seen["batches"] >= 1 and seen["refused"] >= 1
    assert events(db, "worker_quarantined") == 1
    assert statuses(db) == ["completed", "completed"]
    assert generation_rows(db) == reference


def _seed_with_two_unchecked_then_a_check(fraction: float) -> int:
    """A spot-check seed under which the two results after probation are not checked and
    the third is: two lies are applied as sent before the worker is caught."""
    for seed in range(10_000):
        draws = random.Random(seed)
        if [draws.random() < fraction for _ in range(3)] == [False, False, True]:
            return seed
    raise AssertionError("no such seed")


def test_lies_applied_before_the_worker_was_caught_are_rewound_exactly(
        tmp_path: Path, reference: list[tuple]) -> None:
    """Honest through probation, then all-zero trajectories: the first two lies are applied
    unchecked, the third is checked and caught; the runs that used the lies go back to a
    snapshot before them and are computed again, and no wrong row remains."""
    fraction = 0.3
    env = {"BFC_PROBATION_RESULTS": "2", "BFC_SPOT_CHECK_FRACTION": str(fraction),
           "BFC_SPOT_CHECK_SEED": str(_seed_with_two_unchecked_then_a_check(fraction))}
    sent = []

    def sly(peer: Peer) -> None:
        peer.declare_worker("sly")
        while not peer.stop.is_set():
            body = peer.ask("sly")
            if body is None or body["type"] != "batch":
                time.sleep(0.2)
                continue
            episodes = body["seeds"]["shape"][0]
            trajectories = honest(body) if len(sent) < 2 else zeros(episodes)
            sent.append(body["batch_id"])
            peer.send(peer.result("sly", body["batch_id"], body["lease"], trajectories))

    db = attack_while_serving(tmp_path, sly, "--workers", "0", env=env,
                              worker_when=lambda db: events(db, "worker_quarantined") == 1)
    assert 5 <= len(sent) <= 6, sent  # (a 6th may be leased while the 5th is checked)
    assert events(db, "run_rewound") >= 1
    assert events(db, "row_mismatch") == 0
    assert statuses(db) == ["completed", "completed"]
    assert generation_rows(db) == reference


def _guess_batches(peer: Peer) -> list[tuple[str, int]]:
    """(batch id, episodes) of the batches each run is likely on, read from status."""
    status = peer.status()
    guesses = []
    for run_id, done, _total, *_ in (status or {}).get("runs", []):
        guesses += [(f"{run_id}:{step}", 51) for step in (done, done + 1, done + 2)]
    return guesses


def test_results_and_failures_for_guessed_batch_ids_without_a_lease_change_nothing(
        tmp_path: Path, reference: list[tuple]) -> None:
    """Two peers read the runs' progress from status and send, for the batches each run is
    likely on, made-up lease tokens: one results of zeros (under its own id and the local
    threads'), which are all refused and logged as not from a lease's holder; the other
    failures (under two made-up ids and the local threads'), which fail no run."""
    answers = []
    sent = []

    def guesser(peer: Peer) -> None:
        while not peer.stop.is_set():
            for batch_id, episodes in _guess_batches(peer):
                for worker_id in ("guesser", "local"):
                    answer = peer.send(peer.result(worker_id, batch_id, random_token(),
                                                   zeros(episodes)))
                    if answer is not None:
                        answers.append(answer.get("accepted"))

    def spoofer(peer: Peer) -> None:
        while not peer.stop.is_set():
            for batch_id, _ in _guess_batches(peer):
                for worker_id in ("spoofer-1", "spoofer-2", "local"):
                    peer.send(protocol.encode_failure(peer.experiment, worker_id, batch_id,
                                                      random_token(), "spoofed"))
                    sent.append(batch_id)

    db = attack_while_serving(tmp_path, (guesser, spoofer), "--workers", "1")
    assert answers and not any(answers)
    assert "not from a lease's holder" in (tmp_path / "coordinator.log").read_text()
    assert len(sent) > 30
    assert events(db, "run_failed") == 0
    assert statuses(db) == ["completed", "completed"]
    assert generation_rows(db) == reference


def test_work_requests_that_are_never_answered_do_not_freeze_the_runs(
        tmp_path: Path, reference: list[tuple]) -> None:
    """A different kernel is refused at once and fresh worker ids without a liveliness token
    are refused; meanwhile ids with a token take batches and never answer (each may hold two
    at once), and an idle local thread takes each over: no hoarded batch is left to its 30 s
    deadline (no requeue_deadline event)."""
    reasons: list[str] = []
    hoarded: list[str] = []

    def asker(peer: Peer) -> None:
        answer = peer.ask("other-code", kernel="0" * 16)
        reasons.append(answer["reason"] if answer else "")
        answer = peer.ask("no-token")
        if answer is None or answer["type"] != "stop":  # held 1 s: the runs may end first
            reasons.append(answer["reason"] if answer and answer["type"] == "refused"
                           else repr(answer))
        fresh = 0
        while not peer.stop.is_set():
            fresh += 1
            answer = peer.ask(f"fresh-{fresh}", timeout=3.0)
            if answer is not None and answer["type"] == "refused":
                reasons.append(answer["reason"])

    def hoarder(peer: Peer) -> None:
        for index in range(3):
            peer.declare_worker(f"hoarder-{index}")
        turn = 0
        while not peer.stop.is_set() and len(hoarded) < 4:  # each costs its run 0.5 s
            turn += 1
            answer = peer.ask(f"hoarder-{turn % 3}", timeout=3.0)
            if answer is not None and answer["type"] == "batch":
                hoarded.append(answer["batch_id"])

    db = attack_while_serving(tmp_path, (asker, hoarder), "--workers", "1")
    assert "kernel" in reasons[0]
    assert len(reasons) >= 2, reasons  # at least one tokenless id was refused
    assert all("liveliness" in reason for reason in reasons[1:]), reasons
    assert hoarded
    assert events(db, "requeue_deadline") == 0  # each hoarded batch was taken over
    assert statuses(db) == ["completed", "completed"]
    assert generation_rows(db) == reference


def test_a_fake_coordinator_token_does_not_capture_a_worker(
        tmp_path: Path, reference: list[tuple]) -> None:
    """A token for experiment '0' (sorted before any real one) with a queryable that never
    replies: the worker tries it, backs off from it and serves the real coordinator (the only
    one computing the runs), without a flood of log lines."""
    port = free_port()
    coordinator = start(tmp_path, port, "--workers", "0")
    fake_session = None
    worker = None
    asked: list[float] = []  # work requests that reached the fake (the queries are not kept)
    try:
        fake_session = connect(port)
        token = fake_session.liveliness().declare_token(protocol.key_coordinator("0"))
        silent = fake_session.declare_queryable(protocol.key_work("0"),
                                                lambda query: asked.append(time.monotonic()))
        assert wait_for(lambda: count(tmp_path / "r.db", "select count(*) from runs") == 2, 60)
        assert wait_for(lambda: _real_coordinator_in_view(fake_session), 60)
        worker = start_worker(port, "--verbose", log=tmp_path / "worker.log")
        assert coordinator.wait(180) == 0, (tmp_path / "coordinator.log").read_text()
        worker.wait(30)
        silent.undeclare()
        token.undeclare()
    finally:
        for process in (coordinator, worker):
            if process is not None and process.poll() is None:
                process.kill()
        if fake_session is not None:
            fake_session.close()
    lines = (tmp_path / "worker.log").read_text().splitlines()
    assert 1 <= len(asked) <= 3, asked  # tried, then backed off while the real one answers
    assert len([line for line in lines if "bfc/0" in line or " 0 " in line]) < 40, lines[:50]
    assert len(lines) < 400
    assert generation_rows(tmp_path / "r.db") == reference


def _real_coordinator_in_view(session) -> bool:
    """Whether a coordinator token other than the fake's is in view (the real one serves)."""
    return any(reply.ok is not None and not str(reply.ok.key_expr).startswith("bfc/0/")
               for reply in session.liveliness().get(protocol.COORDINATOR_DISCOVERY_KEY,
                                                     timeout=1.0))


def test_a_worker_pinned_to_a_coordinator_of_another_protocol_version_exits_saying_so(
        tmp_path: Path) -> None:
    import msgpack
    import zenoh

    from bfc.coordinator.service.zenoh_edge import coordinator_config

    port = free_port()
    old = zenoh.open(coordinator_config(f"tcp/127.0.0.1:{port}"))

    def answer(query) -> None:  # what a coordinator of protocol version 1 says
        query.reply_err(msgpack.packb({"v": 1, "exp": "eold", "type": "error",
                                       "reason": "protocol version 2, expected 1"}))
        query.drop()

    token = old.liveliness().declare_token(protocol.key_coordinator("eold"))
    queryable = old.declare_queryable(protocol.key_work("eold"), answer)
    try:
        worker = start_worker(port, "--experiment", "eold", log=tmp_path / "worker.log")
        assert worker.wait(60) == 2
    finally:
        queryable.undeclare()
        token.undeclare()
        old.close()
    text = (tmp_path / "worker.log").read_text()
    assert "refused this worker: protocol version 2, expected 1" in text
    assert len(text.splitlines()) < 10
