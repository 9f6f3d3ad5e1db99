"""A Zenoh client that plays a hostile or faulty peer against a live coordinator (tests only).

It speaks the real protocol (common/protocol.py) over a real Zenoh session, so each test in
tests/service/test_hostile_workers.py is what someone who can reach the coordinator could do.
:func:`honest_rows` is what the attacked runs must still end with: the rows of the same runs
computed in this process, no peer and no coordinator involved.
"""

from __future__ import annotations

import secrets
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import zenoh

from bfc.common import protocol
from bfc.common.constants import N_ROVERS, N_STEPS
from bfc.common.domain import rollout
from bfc.common.numba_cache import kernel_version
from bfc.common.trajectories import Trajectories
from bfc.coordinator.run import Run
from bfc.coordinator.run_records import RunConfig
from bfc.workers.zenoh_edge import worker_config


class Peer:
    def __init__(self, port: int) -> None:
        self.session = connect(port)
        self.experiment = ""
        self.tokens: list[Any] = []
        self.stop = threading.Event()

    def find_experiment(self, timeout: float = 180.0) -> str:
        until = time.monotonic() + timeout
        while time.monotonic() < until:
            for reply in self.session.liveliness().get(protocol.COORDINATOR_DISCOVERY_KEY,
                                                       timeout=1.0):
                if reply.ok is not None:
                    key = str(reply.ok.key_expr)
                    if not key.startswith("bfc/0/"):
                        self.experiment = protocol.experiment_from_coordinator_key(key)
                        return self.experiment
            time.sleep(0.2)
        raise AssertionError("no coordinator found")

    def declare_worker(self, worker_id: str) -> None:
        self.tokens.append(self.session.liveliness().declare_token(
            protocol.key_worker(self.experiment, worker_id)))

    def ask(self, worker_id: str, kernel: str | None = None,
            timeout: float = 5.0) -> dict | None:
        """The coordinator's answer to one work request (None: no answer, or an error)."""
        request = protocol.encode_work_request(self.experiment, worker_id,
                                               kernel or kernel_version())
        for reply in self.session.get(protocol.key_work(self.experiment), payload=request,
                                      timeout=timeout):
            if reply.ok is not None:
                return protocol.unpack(reply.ok.payload.to_bytes(), self.experiment)
        return None

    def send(self, payload: bytes, timeout: float = 5.0) -> dict | None:
        for reply in self.session.get(protocol.key_result(self.experiment), payload=payload,
                                      timeout=timeout):
            if reply.ok is not None:
                return protocol.unpack(reply.ok.payload.to_bytes(), self.experiment)
        return None

    def status(self) -> dict | None:
        for reply in self.session.get(protocol.key_status(self.experiment), timeout=5.0):
            if reply.ok is not None:
                return protocol.unpack(reply.ok.payload.to_bytes(), self.experiment)
        return None

    def result(self, worker_id: str, batch_id: str, lease: str,
               trajectories: Trajectories) -> bytes:
        return protocol.encode_result(self.experiment, worker_id, batch_id, lease,
                                      trajectories, 0.001)

    def close(self) -> None:
        for token in self.tokens:
            token.undeclare()
        self.session.close()


def connect(port: int, timeout: float = 60.0) -> zenoh.Session:
    """A client session to the coordinator on ``port``, once it listens."""
    until = time.monotonic() + timeout
    while True:
        try:
            return zenoh.open(worker_config(f"tcp/127.0.0.1:{port}"))
        except zenoh.ZError:
            if time.monotonic() > until:
                raise
            time.sleep(0.2)


def zeros(episodes: int) -> Trajectories:
    """Well-formed trajectories that are wrong: every observation, move and reward zero."""
    shape = (episodes, N_ROVERS, N_STEPS)
    return Trajectories(obs=np.zeros(shape, np.uint8), moves=np.zeros(shape, np.uint8),
                        targets=np.zeros(shape, np.uint8),
                        rewards=np.zeros((episodes, N_STEPS), np.uint8))


def honest(body: dict) -> Trajectories:
    batch = protocol.decode_batch(body)
    return rollout(batch.move_populations, batch.target_populations, batch.move_members,
                   batch.target_members, batch.seeds, batch.sensing)


def random_token() -> str:
    return secrets.token_hex(16)


def honest_records(variant: str, seed: int, generations: int, evaluation_episodes: int = 100,
                   sensing: int = 0) -> Iterator[tuple]:
    """The rows of the run ``bfc-coordinator start --variant VARIANT --seed SEED
    --generations GENERATIONS`` makes, in tests.support.processes.generation_rows's columns,
    computed here (Run.apply on rollouts of this process) one at a time as they are asked
    for."""
    run = Run(1, RunConfig(variant, seed, sensing, generations, evaluation_episodes))
    while not run.finished:
        batch = run.next_batch()
        record = run.apply(rollout(batch.move_populations, batch.target_populations,
                                   batch.move_members, batch.target_members, batch.seeds,
                                   batch.sensing))
        if record is not None:
            yield (variant, seed, record.generation, record.score, record.trace_lambda,
                   record.mean_fitness, record.best_fitness, record.mean_return,
                   record.best_return, record.critic_f, record.critic_error)


def honest_rows(variant: str, seeds: tuple[int, ...], generations: int,
                evaluation_episodes: int = 100, sensing: int = 0) -> list[tuple]:
    """tests.support.processes.generation_rows of the runs of ``seeds`` (as ``start --runs``
    makes them) with no peer at all, computed here (:func:`honest_records`)."""
    return [row for seed in seeds
            for row in honest_records(variant, seed, generations, evaluation_episodes,
                                      sensing)]
