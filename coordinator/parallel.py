"""Splitting one run's generation across idle cores, with bit-identical results.

Within one generation, the critics of different rovers never read each other's tables, and the
CEM updates of the moving and the targeting populations are independent (SPEC 2 to 4). So a
run's apply can be cut into pieces that write disjoint arrays, run them on several threads (the
kernels release the GIL) and get exactly the numbers of one thread doing them in order.

That only pays when cores would otherwise idle: a single run, whose generations form a serial
chain (apply, then the workers' rollout, then apply...), or the last runs of a sweep. With every
core busy applying other runs, splitting adds only hand-off costs. The service decides
(coordinator/service.py); :class:`Split` is what it hands down to the critic and the CEM.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import Executor, wait
from dataclasses import dataclass

from common.constants import N_ROVERS

#: The critics' rover ranges when a generation is split in two: [first, stop).
ROVER_HALVES: tuple[tuple[int, int], ...] = ((0, N_ROVERS // 2), (N_ROVERS // 2, N_ROVERS))
ALL_ROVERS: tuple[tuple[int, int], ...] = ((0, N_ROVERS),)


@dataclass(frozen=True)
class Split:
    """Run independent pieces of one generation on ``executor`` besides the calling thread.

    The executor must not be the pool the caller itself runs on: a piece queued behind the
    caller's own task would wait for it forever.
    """

    executor: Executor

    def run(self, pieces: Sequence[Callable[[], object]]) -> list[object]:
        """Every piece's result, in order: the first runs on this thread, the others on the
        executor. If any piece raises, the others are still waited for (they write into shared
        arrays), then the first error is raised."""
        return run_pieces(self, pieces)


def run_pieces(split: Split | None, pieces: Sequence[Callable[[], object]]) -> list[object]:
    """``split.run(pieces)``, or every piece in order on this thread when ``split`` is None."""
    if split is None or len(pieces) < 2:
        return [piece() for piece in pieces]
    futures = [split.executor.submit(piece) for piece in pieces[1:]]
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


def rover_ranges(split: Split | None) -> tuple[tuple[int, int], ...]:
    """The rover ranges a critic kernel is called on: halves when split, else all rovers."""
    return ROVER_HALVES if split is not None else ALL_ROVERS
