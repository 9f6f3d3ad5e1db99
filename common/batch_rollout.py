"""A batch's episodes rolled out: the one place a :class:`~bfc.common.protocol.Batch` is
unpacked into the rollout kernel's arguments (pure; no service or Zenoh import).

A worker process (workers/worker.py), the coordinator's local rollout threads
(coordinator/service/rollout_threads.py) and the run's own chained rollouts all roll a batch
out the same way, so they return the same trajectories bit for bit.
"""

from __future__ import annotations

from bfc.common.domain import rollout
from bfc.common.protocol import Batch
from bfc.common.trajectories import Trajectories


def roll_out(batch: Batch, first: int = 0, stop: int | None = None, *,
             check_values: bool = True) -> Trajectories:
    """The trajectories of the batch's episodes ``first`` to ``stop`` (default: all).
    ``check_values``: scan the populations for NaN or negative probabilities first (a batch
    from elsewhere); False for one this process's CEM made (Dirichlet draws: finite, >= 0)."""
    episodes = slice(first, stop)
    return rollout(
        batch.move_populations,
        batch.target_populations,
        batch.move_members[episodes],
        batch.target_members[episodes],
        batch.seeds[episodes],
        batch.sensing,
        check_values=check_values,
        domain=batch.domain,
    )
