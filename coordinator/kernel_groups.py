"""The numba kernels of a generation in groups that compile independently (issue 25).

A cold start compiles about 40 s of CPU of kernels (bench/README.md, "Compile times"). Each
:class:`KernelGroup` compiles one part of a generation by calling its public entry point
(cem.initial_state, solve_rows, cem.update, critic_tables, rollout) on synthetic inputs of
the types a run passes; the entry points normalise their inputs, so the specialisations are
the ones a run uses. The groups fill numba's cache, and coordinator/warm_up.py compiles them
on two cores at once: in its own process and in a child (``python -m
bfc.coordinator.kernel_groups``, which reads pickled groups on stdin and answers ``done``).
A group that depends on another loads that one's kernels from the cache instead of
compiling them again, so it starts once its dependencies are done.

A wrong synthetic type costs time, never bits: warm_up's throwaway run afterwards compiles
whatever the groups missed (tests/test_kernel_cache.py checks that it compiles nothing).
"""

from __future__ import annotations

import base64
import hashlib
import pickle
import sys
from dataclasses import dataclass

import numpy as np

from bfc.common.parameters import DEFAULT_DOMAIN, DomainParameters, Parameters

#: Rough CPU seconds of a cold compile of each kind of group on this 2-core machine
#: (bench/compile_times.py); only their order matters (longest chain first).
_COST = {"fit": 13.0, "sampling": 11.0, "cem": 6.0, "rollout": 4.0}
_CRITIC_COST = {"combined_ensemble": 8.0, "single_ensemble": 5.0, "plain": 4.0,
                "no_critic": 0.1}


@dataclass(frozen=True)
class KernelGroup:
    """``kind``: sampling, fit, cem, critics (of ``variant``) or rollout (of ``domain``)."""

    kind: str
    variant: str = ""
    domain: DomainParameters = DEFAULT_DOMAIN
    after: tuple[str, ...] = ()  #: names of the groups whose kernels this one calls

    @property
    def name(self) -> str:
        if self.kind == "critics":
            return f"critics:{self.variant}"
        if self.kind == "rollout" and self.domain != DEFAULT_DOMAIN:
            return f"rollout:{hashlib.sha256(repr(self.domain).encode()).hexdigest()[:8]}"
        return self.kind

    @property
    def label(self) -> str:
        """What the progress line says is compiling."""
        if self.kind == "critics":
            return f"critics of {self.variant}"
        return {"sampling": "Dirichlet sampling", "fit": "Dirichlet fit",
                "cem": "CEM update", "rollout": "rollout"}[self.kind]

    @property
    def cost(self) -> float:
        if self.kind == "critics":
            from bfc.coordinator.critics import variant

            return _CRITIC_COST.get(variant(self.variant).kernel, 5.0)
        return _COST[self.kind]

    def compile(self) -> None:
        """Compile (or load from numba's cache) this group's kernels."""
        _COMPILERS[self.kind](self)


def plan(variants: list[str], domains: list[DomainParameters] | None = None
         ) -> list[KernelGroup]:
    """The groups of the variants' generations (the CEM's once) and of each domain's rollout
    (the default domain's always: the throwaway runs of warm_up use it)."""
    from bfc.coordinator.critics import variant

    groups = [KernelGroup("sampling"), KernelGroup("fit"),
              KernelGroup("cem", after=("sampling", "fit"))]
    family_last: dict[str, str] = {}
    for name in dict.fromkeys(variants):
        family = variant(name).kernel
        # Variants of one family share kernels: the second loads them from the cache.
        after = (family_last[family],) if family in family_last else ()
        group = KernelGroup("critics", variant=name, after=after)
        family_last[family] = group.name
        groups.append(group)
    for domain in dict.fromkeys([DEFAULT_DOMAIN, *(domains or [])]):
        groups.append(KernelGroup("rollout", domain=domain))
    return groups


def priorities(groups: list[KernelGroup]) -> dict[str, float]:
    """Each group's cost plus the longest chain of groups that wait for it."""
    waiting: dict[str, list[KernelGroup]] = {group.name: [] for group in groups}
    for group in groups:
        for name in group.after:
            waiting[name].append(group)
    found: dict[str, float] = {}

    def chain(group: KernelGroup) -> float:
        if group.name not in found:
            found[group.name] = group.cost + max((chain(next_group)
                                                  for next_group in waiting[group.name]),
                                                 default=0.0)
        return found[group.name]

    return {group.name: chain(group) for group in groups}


def _uniform(rovers: int, members: int, observations: int, actions: int) -> np.ndarray:
    policies = np.full((rovers, members, observations, actions), 1.0 / actions)
    policies.flags.writeable = False
    return policies


def _compile_sampling(group: KernelGroup) -> None:
    from bfc.coordinator.science import cem

    seeds = np.arange(DEFAULT_DOMAIN.rovers, dtype=np.uint64)
    cem.initial_state(seeds, seeds)


def _compile_fit(group: KernelGroup) -> None:
    from bfc.common.parameters import DEFAULT_CEM
    from bfc.coordinator.science.cem_state import state_shapes
    from bfc.coordinator.science.dirichlet_fit import solve_rows

    # As cem._update_kind calls it: the state's read-only alpha and a fresh mean_log.
    alpha = np.ones(state_shapes()["move_alpha"])
    alpha.flags.writeable = False
    rows = alpha.shape[0] * alpha.shape[1]
    mean_log = np.full((rows, alpha.shape[2]), np.log(1.0 / alpha.shape[2]) - 0.5)
    solve_rows(alpha.reshape(rows, alpha.shape[2]), mean_log, float(DEFAULT_CEM.kl_weight))


def _compile_cem(group: KernelGroup) -> None:
    from bfc.common.parameters import DEFAULT_CEM
    from bfc.coordinator.science import cem

    rovers, population = DEFAULT_DOMAIN.rovers, DEFAULT_CEM.population
    seeds = np.arange(rovers, dtype=np.uint64)
    state = cem.initial_state(seeds, seeds)
    fitness = np.linspace(0.0, 1.0, population * rovers).reshape(population, rovers)
    order = np.tile(np.arange(population, dtype=np.int64), (rovers, 1))
    cem.update(state, fitness, fitness, order, order, seeds, seeds)


def _trajectories(domain: DomainParameters, episodes: int):
    from bfc.common.trajectories import Trajectories

    shape = (episodes, domain.rovers, domain.steps)
    return Trajectories(obs=np.zeros(shape, dtype=np.uint8),
                        moves=np.zeros(shape, dtype=np.uint8),
                        targets=np.zeros(shape, dtype=np.uint8),
                        rewards=np.zeros((episodes, domain.steps), dtype=np.uint8))


def _compile_critics(group: KernelGroup) -> None:
    from bfc.coordinator.critics import critic_tables, variant

    spec, parameters = variant(group.variant), Parameters()
    tables = critic_tables.initial_tables(spec, parameters)
    teams = parameters.cem.teams
    trajectories = _trajectories(parameters.domain, teams + 1)
    critic_tables.train_and_score(spec, parameters, tables,
                                  trajectories.select(slice(0, teams)), 0)
    critic_tables.evaluate(spec, parameters, tables,
                           trajectories.select(slice(teams, teams + 1)))


def _compile_rollout(group: KernelGroup) -> None:
    from bfc.common.constants import N_MOVES
    from bfc.common.domain import rollout

    domain = group.domain
    move = _uniform(domain.rovers, 1, domain.observations, N_MOVES).astype(np.float32)
    target = _uniform(domain.rovers, 1, domain.observations,
                      domain.target_types).astype(np.float32)
    members = np.zeros((1, domain.rovers), dtype=np.int64)
    rollout(move, target, members, members, np.zeros(1, dtype=np.uint64), 0, domain=domain)


_COMPILERS = {"sampling": _compile_sampling, "fit": _compile_fit, "cem": _compile_cem,
              "critics": _compile_critics, "rollout": _compile_rollout}


def encode(group: KernelGroup) -> bytes:
    """One line of the child's input."""
    return base64.b64encode(pickle.dumps(group)) + b"\n"


def _serve() -> int:
    """The child: compile each group read from stdin, answer ``done NAME`` (or ``failed NAME
    reason``); the end of stdin ends it."""
    for line in sys.stdin.buffer:
        group: KernelGroup = pickle.loads(base64.b64decode(line))
        try:
            group.compile()
            answer = f"done {group.name}"
        except Exception as error:  # the parent's throwaway run compiles it instead
            answer = f"failed {group.name} {type(error).__name__}: {error}"[:300]
        sys.stdout.write(answer.replace("\n", " ") + "\n")
        sys.stdout.flush()
    return 0


if __name__ == "__main__":
    try:
        sys.exit(_serve())
    except (KeyboardInterrupt, BrokenPipeError):  # Ctrl-C, or the parent went away
        sys.exit(130)
