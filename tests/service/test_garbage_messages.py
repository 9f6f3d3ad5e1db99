"""Corrupt and foreign messages over real Zenoh: rejected, logged, and nothing is lost.

The messages are sent at once, before any worker is there; then a worker computes the run,
whose rows must be those of the same run computed in this process."""

from __future__ import annotations

import json
from pathlib import Path

import msgpack
import pytest
import zenoh

from bfc.common import protocol
from tests.support.hostile import honest_rows
from tests.support.processes import (
    count,
    free_port,
    generation_rows,
    start_coordinator,
    start_worker,
    wait_for,
)

pytestmark = [pytest.mark.integration, pytest.mark.slow]
ARGUMENTS = ("--variant", "stepwise", "--generations", "30", "--seed", "9")


def client(port: int) -> zenoh.Session:
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps("client"))
    config.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    config.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(config)


def find_experiment(session: zenoh.Session) -> str | None:
    for reply in session.liveliness().get(protocol.COORDINATOR_DISCOVERY_KEY, timeout=1.0):
        if reply.ok is not None:
            return protocol.experiment_from_coordinator_key(str(reply.ok.key_expr))
    return None


def serving(session: zenoh.Session, experiment: str) -> bool:
    """Whether the coordinator's service loop answers (its status)."""
    return any(reply.ok is not None
               for reply in session.get(protocol.key_status(experiment), timeout=1.0))


def test_garbage_on_every_key_is_rejected_and_the_run_is_unharmed(tmp_path: Path) -> None:
    db, port = tmp_path / "attacked.db", free_port()
    coordinator = start_coordinator(db, port, *ARGUMENTS, "--workers", "0",
                                    log=tmp_path / "coordinator.log")
    session = None
    worker = None
    try:
        assert wait_for(lambda: _can_connect(port), 120, interval=0.2)
        session = client(port)
        assert wait_for(lambda: find_experiment(session) is not None, 60)
        experiment = find_experiment(session)
        assert wait_for(lambda: serving(session, experiment), 60)
        bad_payloads = [
            b"\xc1 not msgpack",
            msgpack.packb({"v": 99, "exp": experiment, "type": "result"}),
            msgpack.packb({"v": protocol.PROTOCOL_VERSION, "exp": "someone-else",
                           "type": "result"}),
            protocol.pack(experiment, "result", worker_id="evil", batch_id="1:0",
                          obs={"dtype": "uint8", "shape": [51, 4, 100], "data": b"x"}),
            protocol.pack(experiment, "result", worker_id="evil", batch_id="999:999"),
            protocol.pack(experiment, "work_request"),  # no worker id
            protocol.pack(experiment, "ack", accepted=True),
        ]
        # every query at once (each get returns its replies' channel), then their replies
        pending = [session.get(key, payload=payload, timeout=5.0)
                   for key in (protocol.key_result(experiment), protocol.key_work(experiment))
                   for payload in bad_payloads]
        answers = [reply.ok is not None for replies in pending for reply in replies]
        assert answers and answers.count(True) <= len(bad_payloads)  # mostly errors
        assert coordinator.poll() is None  # still serving
        worker = start_worker(port, log=tmp_path / "worker.log")
        assert coordinator.wait(240) == 0
    finally:
        if session is not None:
            session.close()
        for process in (coordinator, worker):
            if process is not None and process.poll() is None:
                process.kill()
    # counted, not written one by one: a row per kind and sender sums them up
    rejected = ("select coalesce(sum(json_extract(detail, '$.count')), 0) from events "
                "where kind = 'rejected_messages'")
    assert count(db, rejected) >= 6
    assert count(db, "select count(*) from events where kind = 'rejected_messages'") < 12
    assert generation_rows(db) == honest_rows("stepwise", (9,), 30)


def _can_connect(port: int) -> bool:
    import socket

    with socket.socket() as sock:
        sock.settimeout(0.2)
        return sock.connect_ex(("127.0.0.1", port)) == 0
