"""Rollouts on threads of the coordinator's own process: its local workers.

A remote worker (``bfc-worker``) gets a batch as 580 KB of msgpack over Zenoh, decodes and
checks it, rolls it out and sends 66 KB of trajectories back. On the coordinator's own machine
that round trip is pure overhead: a worker process spent 5 ms of CPU per batch for a 2.5 ms
rollout, and each generation of a single run waited on two process hand-offs
(bench/README.md). So the coordinator's local workers are threads: each leases batches from
the same scheduler as remote workers (local ones first), runs the same rollout kernel (which
releases the GIL) on the batch object itself, and hands the trajectories straight to the apply.
Remote workers on other machines keep working exactly as before, and share the queue.

When cores would otherwise idle (a single run's serial chain, the end of a sweep), one
batch's episodes are split over two threads. Episodes are independent and each has its own
random stream, so the trajectories are identical either way.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np

from bfc.common import batch_rollout
from bfc.common.protocol import Batch
from bfc.common.trajectories import Trajectories
from bfc.coordinator.science.pieces import Split, run_pieces

#: The scheduler's worker id for every local rollout thread (their leases never outlive the
#: process, so they need no separate identities).
LOCAL_WORKER_ID = "local"


def roll_out(batch: Batch, split: Split | None = None) -> Trajectories:
    """The batch's trajectories; with ``split``, its episodes in two halves on two threads."""
    episodes = batch.seeds.shape[0]
    if split is None or episodes < 2:
        return _roll_out_range(batch, 0, episodes)
    half = (episodes + 1) // 2
    parts = run_pieces(split, [
        lambda: _roll_out_range(batch, 0, half),
        lambda: _roll_out_range(batch, half, episodes),
    ])
    return Trajectories(**{
        name: np.concatenate([getattr(part, name) for part in parts])
        for name in ("obs", "moves", "targets", "rewards")
    })


def _roll_out_range(batch: Batch, first: int, stop: int) -> Trajectories:
    # made by this process's CEM: Dirichlet draws, finite, >= 0
    return batch_rollout.roll_out(batch, first, stop, check_values=False)


class LocalRollouts:
    """``threads`` rollout threads. Driven by the service loop's thread only: it asks
    :meth:`idle`, calls :meth:`start`, and calls :meth:`finished` when the done callback's
    event comes back to it."""

    def __init__(self, threads: int) -> None:
        if threads < 0:
            raise ValueError("threads must be >= 0")
        self.threads = threads
        self._running = 0
        self._pool = (
            ThreadPoolExecutor(max_workers=threads, thread_name_prefix="bfc-rollout")
            if threads
            else None
        )

    def idle(self) -> int:
        return self.threads - self._running

    def start(
        self,
        batch: Batch,
        split: Split | None,
        on_done: Callable[[Future], None],
    ) -> None:
        """Roll ``batch`` out on an idle thread; ``on_done(future)`` runs on that thread."""
        if self._pool is None or self._running >= self.threads:
            raise RuntimeError("no idle local rollout thread")
        self._running += 1
        future = self._pool.submit(roll_out, batch, split)
        future.add_done_callback(on_done)

    def reserve(self) -> None:
        """Count a rollout that another thread runs itself (see the service's applies)."""
        if self._running >= self.threads:
            raise RuntimeError("no idle local rollout thread")
        self._running += 1

    def finished(self) -> None:
        """One rollout, started or reserved, is over."""
        self._running -= 1

    def shutdown(self) -> None:
        """Wait for the rollouts in flight (their results are then ignored)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
