"""Cutting one run's generation into independent pieces, with bit-identical results.

Within one generation, the critics of different rovers never read each other's tables, and the
CEM updates of the moving and the targeting populations are independent (method §2 to 4). So a
run's apply can be cut into pieces that write disjoint arrays; whoever runs them, in whatever
order or on however many threads, gets exactly the numbers of one thread doing them in order.

The science only cuts: a :data:`Split` is a plain callable, handed down by the caller, that
runs a list of pieces and returns their results in order. The service decides when splitting
pays and supplies one backed by threads (coordinator/service/compute.py); None means "run the
pieces here, in order".
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from bfc.common.constants import N_ROVERS

#: Runs every piece and returns their results in order (see the module docstring).
Split = Callable[[Sequence[Callable[[], object]]], list[object]]

#: The critics' rover ranges when a generation is split in two: [first, stop).
ROVER_HALVES: tuple[tuple[int, int], ...] = ((0, N_ROVERS // 2), (N_ROVERS // 2, N_ROVERS))
ALL_ROVERS: tuple[tuple[int, int], ...] = ((0, N_ROVERS),)


def run_pieces(split: Split | None, pieces: Sequence[Callable[[], object]]) -> list[object]:
    """``split(pieces)``, or every piece in order on this thread when ``split`` is None."""
    if split is None or len(pieces) < 2:
        return [piece() for piece in pieces]
    return split(pieces)


def rover_ranges(split: Split | None, rovers: int = N_ROVERS) -> tuple[tuple[int, int], ...]:
    """The rover ranges a critic kernel is called on: halves when split, else all rovers."""
    if rovers == N_ROVERS:
        return ROVER_HALVES if split is not None else ALL_ROVERS
    return ((0, rovers // 2), (rovers // 2, rovers)) if split is not None else ((0, rovers),)
