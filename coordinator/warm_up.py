"""Compiling the numba kernels before a service needs them (an edge of the run engine).

On a cold numba cache this is most of a new user's wait for the first generation (issue 25,
bench/README.md "Compile times"), so the kernels are compiled in groups
(coordinator/kernel_groups.py) on every core: in this process and, once a real compile has
started (a warm cache only loads, and needs no help), in child processes that fill the cache;
a group that calls another's kernels waits for it and then loads them. A throwaway run of
each variant afterwards loads everything into this process, and compiles anything the
groups missed.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
from collections.abc import Callable

from bfc.common.domain import rollout
from bfc.common.interrupts import compiling
from bfc.common.parameters import Parameters
from bfc.coordinator import kernel_groups
from bfc.coordinator.kernel_groups import KernelGroup
from bfc.coordinator.run import Run
from bfc.coordinator.run_records import RunConfig

#: on_progress(done, total, running, compiling): groups done, groups in all, the labels of
#: those in hand, and whether numba has compiled anything yet (else it only loads its cache)
Progress = Callable[[int, int, list[str], bool], None]


def warm_up(variants: list[str], on_progress: Progress | None = None,
            domains: list | None = None, processes: int | None = None) -> None:
    """Compile (or load from numba's cache) every kernel the given variants use, so the
    service loop never stalls on a compile while workers wait (and batches pass their
    deadline); and the rollout kernel of each of ``domains`` (DomainParameters: one kernel per
    domain, common/domain.py). ``processes``: how many processes compile at once (default:
    the usable cores; 1 compiles in this process only). ``on_progress`` is called whenever a
    group starts or ends (for a progress display)."""
    names = list(dict.fromkeys(variants))
    domains = list(dict.fromkeys(domains or []))
    if processes is None:
        processes = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (
            os.cpu_count() or 1)
    with compiling():
        _Scheduler(kernel_groups.plan(names, domains), processes, on_progress).run()
        _throwaway_runs(names)
        for domain in domains:
            config = RunConfig("no_critic", seed=0, sensing=0, generations=1,
                               evaluation_episodes=0, parameters=Parameters(domain=domain))
            batch = Run(0, config).next_batch()
            rollout(batch.move_populations, batch.target_populations, batch.move_members,
                    batch.target_members, batch.seeds, batch.sensing, domain=domain)


def _throwaway_runs(names: list[str]) -> None:
    """A one-generation run of each variant, in-process: every kernel it calls is loaded
    (or, if no group compiled it, compiled) here."""
    for name in names:
        run = Run(0, RunConfig(name, seed=0, sensing=0, generations=1, evaluation_episodes=1))
        while not run.finished:
            batch = run.next_batch()
            run.apply(rollout(batch.move_populations, batch.target_populations,
                              batch.move_members, batch.target_members, batch.seeds,
                              batch.sensing))


class _Scheduler:
    """Hands the groups, longest chain first and each after its dependencies, to this
    process's thread and to one feeder thread per child process."""

    def __init__(self, groups: list[KernelGroup], processes: int,
                 on_progress: Progress | None) -> None:
        ranks = kernel_groups.priorities(groups)
        self.pending = sorted(groups, key=lambda group: -ranks[group.name])
        self.total = len(groups)
        self.done: set[str] = set()
        self.running: dict[str, str] = {}  # name -> label
        self.children_wanted = max(0, min(processes, len(groups)) - 1)
        self.children: list[subprocess.Popen] = []
        self.feeders: list[threading.Thread] = []
        self.condition = threading.Condition()
        self.on_progress = on_progress
        self.failure: BaseException | None = None
        self.compiling = False

    def run(self) -> None:
        from numba.core import event

        listener = _FirstCompile(self._start_children, threading.current_thread())
        try:
            with event.install_listener("numba:compile", listener):
                self._work(None)
            if self.failure is None:
                for feeder in self.feeders:
                    feeder.join()
        finally:
            for child in self.children:
                _stop(child, kill=self.failure is not None)
        if self.failure is not None:
            raise self.failure

    def _report(self) -> None:
        if self.on_progress is not None:
            self.on_progress(len(self.done), self.total, list(self.running.values()),
                             self.compiling)

    def _next(self) -> KernelGroup | None:
        """The first pending group whose dependencies are done (waiting for one); None when
        none is left."""
        with self.condition:
            while True:
                if self.failure is not None:
                    return None
                for group in self.pending:
                    if all(name in self.done for name in group.after):
                        self.pending.remove(group)
                        self.running[group.name] = group.label
                        self._report()
                        return group
                if not self.pending:
                    return None
                self.condition.wait()

    def _finish(self, group: KernelGroup) -> None:
        with self.condition:
            self.running.pop(group.name, None)
            self.done.add(group.name)
            self._report()
            self.condition.notify_all()

    def _work(self, child: subprocess.Popen | None) -> None:
        while (group := self._next()) is not None:
            try:
                if child is None:
                    group.compile()
                elif not _ask(child, group):
                    child = None  # the child is gone: this thread stops, the rest go on
                    with self.condition:
                        self.pending.append(group)
                        self.running.pop(group.name, None)
                        self.condition.notify_all()
                    return
            except BaseException as error:  # Ctrl-C or a bug: stop every thread
                with self.condition:
                    self.failure = self.failure or error
                    self.condition.notify_all()
                return
            self._finish(group)

    def _start_children(self) -> None:
        """At the first real compile (called from numba, in the scheduler's thread, once)."""
        self.compiling = True
        for _ in range(self.children_wanted):
            child = subprocess.Popen([sys.executable, "-m", "bfc.coordinator.kernel_groups"],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL)
            self.children.append(child)
            feeder = threading.Thread(target=self._work, args=(child,), daemon=True,
                                      name="kernel-compile-feeder")
            self.feeders.append(feeder)
            feeder.start()


class _FirstCompile:
    """A numba:compile listener that calls ``action`` once, at the first compile in
    ``thread`` (the one that runs the scheduler; warm_up may run in any thread)."""

    def __new__(cls, action: Callable[[], None], thread: threading.Thread):
        from numba.core import event

        class Listener(event.Listener):
            def __init__(self) -> None:
                self.fired = False

            def on_start(self, compiled) -> None:
                if not self.fired and threading.current_thread() is thread:
                    self.fired = True
                    action()

            def on_end(self, compiled) -> None:
                pass

        return Listener()


def _ask(child: subprocess.Popen, group: KernelGroup) -> bool:
    """Have ``child`` compile ``group``; False if the child is gone (its work is redone)."""
    try:
        child.stdin.write(kernel_groups.encode(group))
        child.stdin.flush()
        answer = child.stdout.readline().decode(errors="replace")
    except (BrokenPipeError, OSError, ValueError):
        return False
    return answer.startswith(("done ", "failed "))


def _stop(child: subprocess.Popen, kill: bool = False) -> None:
    if kill:
        child.kill()
    try:
        child.stdin.close()
    except OSError:
        pass
    try:
        child.wait(timeout=2)
    except subprocess.TimeoutExpired:
        child.kill()
        child.wait()
