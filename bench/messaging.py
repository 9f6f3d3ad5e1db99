"""What one batch costs in messaging: msgpack encode/decode and a Zenoh round trip each way.

A batch's life on the wire (docs/design.md §2.4), all measured here with the project's own code:

- coordinator ``encode_batch`` (when the batch is submitted);
- worker ``unpack`` + ``decode_batch`` (validation included);
- worker ``encode_result``; coordinator ``decode_result_query`` + ``trajectories_for``
  (validation included);
- the small envelopes: ``work_request`` packed by the worker and read by the coordinator, the
  ``ack`` packed by the coordinator;
- Zenoh ``work``: a ``get`` with the work request whose reply carries the real batch bytes;
- Zenoh ``result``: a ``get`` whose payload is the real result bytes, answered with an ack.

The two Zenoh round trips use a peer listening on a free loopback port
(coordinator/service/zenoh_edge.py's config) and a client connected to it (workers/zenoh_edge.py's),
both in this process, with the queryables answering at once from the Zenoh callback (the real
coordinator hands queries to its service loop first, which adds a queue hop and a wake-up).
Each figure is the median of ``repeats`` timings after 20 untimed ones.
"""

from __future__ import annotations

import socket
import statistics
import time

import numpy as np

from bench.inprocess import plain_step, roll
from bfc.common import protocol
from bfc.common.constants import N_TEAMS
from bfc.coordinator.run import Run
from bfc.coordinator.run_records import RunConfig
from bfc.coordinator.warm_up import warm_up

LEASE = "aaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaa"  # a lease token

EXPERIMENT = "ebench00001"
_WARMUP = 20


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def real_batch(variant: str = "bidi_ens_td_lambda", generations: int = 20):
    """A batch and its trajectories of a run ``generations`` generations in."""
    warm_up([variant])
    run = Run(1, RunConfig(variant, seed=7, sensing=0, generations=generations + 5))
    for _ in range(generations):
        plain_step(run)
    batch = run.next_batch()
    return batch, roll(batch)


def _median_ms(function, repeats: int) -> dict[str, float]:
    for _ in range(_WARMUP):
        function()
    samples = []
    for _ in range(repeats):
        started = time.perf_counter()
        function()
        samples.append((time.perf_counter() - started) * 1e3)
    return {
        "median_ms": statistics.median(samples),
        "p90_ms": float(np.percentile(samples, 90)),
        "min_ms": min(samples),
    }


def codec(batch, trajectories, repeats: int) -> dict[str, object]:
    batch_bytes = protocol.encode_batch(EXPERIMENT, batch, LEASE)
    result_bytes = protocol.encode_result(EXPERIMENT, "w1", batch.batch_id, LEASE, trajectories,
                                          0.001)
    request = protocol.encode_work_request(EXPERIMENT, "w1", "k")
    episodes = trajectories.episodes

    def read_request():
        protocol.decode_work_query(request, EXPERIMENT)

    def envelopes():
        protocol.encode_work_request(EXPERIMENT, "w1", "k")
        read_request()
        ack = protocol.pack(EXPERIMENT, "ack", accepted=True, reason="accepted")
        protocol.unpack(ack, EXPERIMENT)

    timings = {
        "encode_batch": _median_ms(
            lambda: protocol.encode_batch(EXPERIMENT, batch, LEASE), repeats),
        "decode_batch": _median_ms(
            lambda: protocol.decode_batch(protocol.unpack(batch_bytes, EXPERIMENT)), repeats
        ),
        "encode_result": _median_ms(
            lambda: protocol.encode_result(
                EXPERIMENT, "w1", batch.batch_id, LEASE, trajectories, 0.001
            ),
            repeats,
        ),
        "decode_result": _median_ms(
            lambda: protocol.decode_result_query(result_bytes, EXPERIMENT).trajectories_for(
                episodes),
            repeats,
        ),
        "envelopes": _median_ms(envelopes, repeats),
    }
    return {
        "batch_bytes": len(batch_bytes),
        "result_bytes": len(result_bytes),
        "episodes_per_batch": episodes,
        "training_episodes": N_TEAMS,
        "timings": timings,
        "total_ms": sum(t["median_ms"] for t in timings.values()),
        "payloads": (batch_bytes, result_bytes, request),
    }


def zenoh_round_trips(batch_bytes: bytes, result_bytes: bytes, request: bytes,
                      repeats: int) -> dict[str, object]:
    import zenoh

    from bfc.coordinator.service.zenoh_edge import coordinator_config
    from bfc.coordinator.service.zenoh_edge import open_session as open_peer
    from bfc.workers.zenoh_edge import open_session as open_client
    from bfc.workers.zenoh_edge import worker_config

    listen = f"tcp/127.0.0.1:{free_port()}"
    ack = protocol.pack(EXPERIMENT, "ack", accepted=True, reason="accepted")
    work_key, result_key = protocol.key_work(EXPERIMENT), protocol.key_result(EXPERIMENT)

    def on_work(query: zenoh.Query) -> None:
        query.payload.to_bytes()
        query.reply(work_key, batch_bytes)
        query.drop()

    def on_result(query: zenoh.Query) -> None:
        query.payload.to_bytes()
        query.reply(result_key, ack)
        query.drop()

    peer = open_peer(coordinator_config(listen), listen)
    client = None
    try:
        queryables = [peer.declare_queryable(work_key, on_work),
                      peer.declare_queryable(result_key, on_result)]
        client = open_client(worker_config(listen), listen)

        def get(key: str, payload: bytes, expected: int) -> None:
            replies = [r.ok for r in client.get(key, payload=payload, timeout=10.0)]
            got = [r.payload.to_bytes() for r in replies if r is not None]
            if len(got) != 1 or len(got[0]) != expected:
                raise RuntimeError(f"zenoh get {key}: {len(got)} replies")

        _wait_for_route(lambda: get(work_key, request, len(batch_bytes)))
        work = _median_ms(lambda: get(work_key, request, len(batch_bytes)), repeats)
        result = _median_ms(lambda: get(result_key, result_bytes, len(ack)), repeats)
        for queryable in queryables:
            queryable.undeclare()
    finally:
        if client is not None:
            client.close()
        peer.close()
    return {
        "listen": listen,
        "work_round_trip": work,
        "result_round_trip": result,
        "total_ms": work["median_ms"] + result["median_ms"],
    }


def _wait_for_route(probe, timeout: float = 15.0) -> None:
    """The client learns the queryables a moment after connecting: retry until one answers."""
    until = time.monotonic() + timeout
    while True:
        try:
            probe()
            return
        except RuntimeError:
            if time.monotonic() > until:
                raise
            time.sleep(0.05)


def measure(repeats: int, compute_ms: float | None, compute_variant: str) -> dict[str, object]:
    """Codec + transport per batch, and their share of one batch's compute."""
    batch, trajectories = real_batch(compute_variant)
    codecs = codec(batch, trajectories, repeats)
    batch_bytes, result_bytes, request = codecs.pop("payloads")
    transport = zenoh_round_trips(batch_bytes, result_bytes, request, repeats)
    overhead = codecs["total_ms"] + transport["total_ms"]
    return {
        "repeats": repeats,
        "codec": codecs,
        "zenoh": transport,
        "overhead_ms_per_batch": overhead,
        "compute_variant": compute_variant,
        "compute_ms_per_batch": compute_ms,
        "overhead_percent_of_compute": (
            None if not compute_ms else 100.0 * overhead / compute_ms
        ),
    }
