"""Compiling the numba kernels before a service needs them (an edge of the run engine)."""

from __future__ import annotations

from collections.abc import Callable

from bfc.common.domain import rollout
from bfc.common.interrupts import compiling
from bfc.common.parameters import Parameters
from bfc.coordinator.run import Run
from bfc.coordinator.run_records import RunConfig


def warm_up(variants: list[str], on_variant: Callable[[int, int, str], None] | None = None,
            domains: list | None = None) -> None:
    """Compile (or load from numba's cache) every kernel the given variants use, by driving a
    one-generation throwaway run of each in-process, so the service loop never stalls on a
    compile while workers wait (and batches pass their deadline); and the rollout kernel of
    each of ``domains`` (DomainParameters: one kernel per domain, common/domain.py).
    ``on_variant(index, count, name)`` is called before each variant's (for a progress
    display)."""
    names = list(dict.fromkeys(variants))
    with compiling():
        _warm_up(names, on_variant)
        for domain in dict.fromkeys(domains or []):
            config = RunConfig("no_critic", seed=0, sensing=0, generations=1,
                               evaluation_episodes=0, parameters=Parameters(domain=domain))
            batch = Run(0, config).next_batch()
            rollout(batch.move_populations, batch.target_populations, batch.move_members,
                    batch.target_members, batch.seeds, batch.sensing, domain=domain)


def _warm_up(names: list[str], on_variant: Callable[[int, int, str], None] | None) -> None:
    for index, name in enumerate(names):
        if on_variant is not None:
            on_variant(index, len(names), name)
        run = Run(0, RunConfig(name, seed=0, sensing=0, generations=1, evaluation_episodes=1))
        while not run.finished:
            batch = run.next_batch()
            run.apply(
                rollout(
                    batch.move_populations,
                    batch.target_populations,
                    batch.move_members,
                    batch.target_members,
                    batch.seeds,
                    batch.sensing,
                )
            )
