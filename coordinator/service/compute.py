"""Where the coordinator's computing happens: one policy for threads, splits and chaining.

The coordinator process computes on three kinds of thread, each a pool of its own so that no
task ever waits behind the task that waits for it:

- **apply threads** (``apply_threads``, one per core): train a run's critics, run its CEM and
  prepare its next batch (coordinator/run.py). The kernels release the GIL, so different runs'
  applies run in parallel;
- **split helpers** (``apply_threads - 1``): the second half of one run's generation, cut into
  independent pieces (coordinator/science/pieces.py), while cores would otherwise idle;
- **rollout threads** (``local_threads``, coordinator/service/rollout_threads.py): the
  coordinator's local workers.

The policy, in :class:`ComputePolicy`:

- *split* a generation only while other applies use under half of the cores: a single run's
  serial chain, or a sweep's last runs. With every core busy applying other runs, splitting
  adds only hand-off costs;
- *chain*: an apply thread rolls its run's next batch out itself (saving two thread hand-offs
  per generation) when a local rollout thread is idle and nothing else waits for one, or when
  no remote worker is there to take the batch anyway.

Every choice changes who computes what, never a number.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import Executor, ThreadPoolExecutor, wait
from dataclasses import dataclass


@dataclass(frozen=True)
class ThreadSplit:
    """A :data:`~bfc.coordinator.science.pieces.Split` backed by an executor: the first piece
    runs on the calling thread, the others on ``executor``.

    The executor must not be the pool the caller itself runs on: a piece queued behind the
    caller's own task would wait for it forever.
    """

    executor: Executor

    def __call__(self, pieces: Sequence[Callable[[], object]]) -> list[object]:
        """Every piece's result, in order. If any piece raises, the others are still waited
        for (they write into shared arrays), then the first error is raised."""
        futures = [self.executor.submit(piece) for piece in pieces[1:]]
        first_error: BaseException | None = None
        first = None
        try:
            first = pieces[0]()
        except BaseException as error:  # re-raised below, after the other pieces have finished
            first_error = error
        wait(futures)
        results = [first]
        for future in futures:
            error = future.exception()
            if error is not None and first_error is None:
                first_error = error
            results.append(None if error is not None else future.result())
        if first_error is not None:
            raise first_error
        return results


class ComputePolicy:
    """The apply pool, the split helpers and the decisions of when to split and chain."""

    def __init__(self, apply_threads: int) -> None:
        self.apply_threads = apply_threads
        self.applies = ThreadPoolExecutor(max_workers=apply_threads, thread_name_prefix="bfc-apply")
        helpers = apply_threads - 1
        self._helpers = (
            ThreadPoolExecutor(max_workers=helpers, thread_name_prefix="bfc-split")
            if helpers > 0
            else None
        )
        self._split = ThreadSplit(self._helpers) if self._helpers is not None else None

    def split_for(self, applies_running: int) -> ThreadSplit | None:
        """The split while other applies use under half of the cores, else None."""
        return self._split if 2 * applies_running < self.apply_threads else None

    @staticmethod
    def chain(idle_rollout_threads: int, queued_batches: int, remote_workers: int) -> bool:
        """Whether an apply should roll its run's next batch out itself (see the module)."""
        return idle_rollout_threads > 0 and (queued_batches == 0 or remote_workers == 0)

    def shutdown(self) -> None:
        """Wait for the applies in flight, then for their helpers."""
        self.applies.shutdown(wait=True)
        if self._helpers is not None:
            self._helpers.shutdown(wait=True)
