"""A worker whose result goes unanswered sends it again (real Zenoh on loopback, in-process).

The stand-in coordinator below is a bare Zenoh peer: it hands out one real batch, lets the
first copy of the result time out (it never answers it), and acknowledges the second."""

from __future__ import annotations

import threading

import zenoh

from bfc.common import protocol
from bfc.coordinator.run import Run
from bfc.coordinator.run_records import RunConfig
from bfc.coordinator.service.zenoh_edge import coordinator_config
from bfc.workers.worker import Worker, WorkerSettings
from bfc.workers.zenoh_edge import worker_config
from tests.support.processes import free_port

LEASE = "aaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaa"  # a lease token

EXPERIMENT = "eresend0001"


def test_a_result_whose_answer_is_lost_is_sent_again() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    batch = Run(1, RunConfig("stepwise", seed=3, sensing=0, generations=2)).next_batch()
    encoded = protocol.encode_batch(EXPERIMENT, batch, LEASE)
    results: list[str] = []
    swallowed: list[zenoh.Query] = []
    handed_out = threading.Event()
    acknowledged = threading.Event()

    def on_work(query: zenoh.Query) -> None:
        if handed_out.is_set():
            query.reply(protocol.key_work(EXPERIMENT), protocol.pack(EXPERIMENT, "stop"))
        else:
            handed_out.set()
            query.reply(protocol.key_work(EXPERIMENT), encoded)
        query.drop()

    def on_result(query: zenoh.Query) -> None:
        body = protocol.unpack(query.payload.to_bytes(), EXPERIMENT)
        results.append(body["batch_id"])
        if len(results) == 1:
            swallowed.append(query)  # never answered: the worker's get times out
            return
        query.reply(protocol.key_result(EXPERIMENT),
                    protocol.pack(EXPERIMENT, "ack", accepted=True, reason="accepted"))
        query.drop()
        acknowledged.set()

    coordinator = zenoh.open(coordinator_config(endpoint))
    try:
        entities = [
            coordinator.declare_queryable(protocol.key_work(EXPERIMENT), on_work),
            coordinator.declare_queryable(protocol.key_result(EXPERIMENT), on_result),
        ]
        token = coordinator.liveliness().declare_token(protocol.key_coordinator(EXPERIMENT))
        session = zenoh.open(worker_config(endpoint))
        try:
            worker = Worker(session, WorkerSettings(request_timeout_seconds=0.5))
            thread = threading.Thread(target=worker.run, daemon=True)
            thread.start()
            assert acknowledged.wait(30)
            thread.join(30)
            assert not thread.is_alive()
        finally:
            session.close()
        token.undeclare()
        for entity in entities:
            entity.undeclare()
    finally:
        for query in swallowed:
            query.drop()
        coordinator.close()
    assert results == [batch.batch_id, batch.batch_id]
    assert worker.batches_done == 1
