"""What a coordinator process is launched with: the command-line options and the experiment
file's ``[service]`` table, resolved once into a frozen :class:`LaunchSettings` (the defaults
that depend on the machine filled in), and the service loop's settings made from it."""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import typer

from bfc.common.endpoints import validate_endpoint
from bfc.common.errors import ConfigurationError
from bfc.coordinator.service.settings import ServiceSettings
from bfc.coordinator.store.write_retry import MAX_UNSAVED_ROWS, WAIT_SECONDS

#: memory a run may need at most (a combined-ensemble run's tables are 16 MB, plus copies)
RUN_MEMORY_BYTES = 48 * 2**20


@dataclass(frozen=True)
class LaunchSettings:
    workers: int  #: local rollout threads of each process
    worker_processes: int
    listen: str  #: the endpoint listened on (a joined process: the one it connects to)
    db: Path
    zenoh_config: Path | None
    deadline: float
    checkpoint_seconds: float
    quiet: bool
    procs: int = 1  #: coordinator processes on this machine (the first plus procs - 1 joined)
    apply_threads: int = 1  #: apply threads of each process
    max_active_runs: int = 8  #: runs each process holds in memory at once
    #: rows held while the database refuses writes before the coordinator stops
    max_unsaved_rows: int = MAX_UNSAVED_ROWS
    #: how long to wait for a database that refuses writes, at start and stop
    db_wait_seconds: float = WAIT_SECONDS


def cores() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
               else os.cpu_count() or 1)


def default_procs(core_count: int) -> int:
    """One process per 6 cores: a process's loop holds the GIL for about 0.6-1 ms of a
    sweep's 8 ms of CPU per generation, so it can feed about 6 cores before the GIL binds
    (bench/README.md, scale model)."""
    return max(1, -(-core_count // 6))


def default_max_active_runs(threads: int) -> int:
    """Enough runs to keep a process's threads busy (each run alternates between an apply
    and a rollout), and no more than half the machine's memory can hold."""
    try:
        available = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError):
        available = 8 * 2**30
    return max(2, min(4 * threads, available // 2 // RUN_MEMORY_BYTES))


def resolve_launch_settings(options: Mapping[str, Any],
                            service: Mapping[str, Any] | None = None) -> LaunchSettings:
    """The settings of a launch: the shared ``options`` by name (app/command_options.py's
    LaunchOptions), under ``start``'s experiment-file ``[service]`` values (``service``,
    resolved: the options given on the command line are already on top of the file; its
    keys that are not launch settings, such as ``again``, are left to the caller). ``None``
    for procs, apply_threads, workers or max_active_runs means "chosen for this machine":
    one process per 6 cores, the cores shared among the processes, 4 runs per thread."""
    values = dict(options)
    values.update((key, value) for key, value in (service or {}).items() if key in values)
    listen = values["listen"]
    try:
        validate_endpoint(listen)
    except ConfigurationError as error:
        raise typer.BadParameter(str(error), param_hint="--listen") from None
    count = cores()
    procs = default_procs(count) if values["procs"] is None else values["procs"]
    share = max(1, count // procs)
    threads = share if values["apply_threads"] is None else values["apply_threads"]
    local_workers = share if values["workers"] is None else values["workers"]
    active = (default_max_active_runs(threads + local_workers)
              if values["max_active_runs"] is None else values["max_active_runs"])
    zenoh_config = values["zenoh_config"]
    return LaunchSettings(
        workers=local_workers, worker_processes=values["worker_processes"], listen=listen,
        db=Path(values["db"]), zenoh_config=None if zenoh_config is None else Path(zenoh_config),
        deadline=float(values["deadline"]),
        checkpoint_seconds=float(values["checkpoint_seconds"]), quiet=values["quiet"],
        procs=procs, apply_threads=threads, max_active_runs=active,
        max_unsaved_rows=values["max_unsaved_rows"], db_wait_seconds=values["db_wait_seconds"],
    )


def service_settings(settings: LaunchSettings) -> ServiceSettings:
    """The service loop's settings for a process launched with ``settings``."""
    return ServiceSettings(
        deadline_seconds=settings.deadline,
        checkpoint_seconds=settings.checkpoint_seconds,
        apply_threads=settings.apply_threads,
        local_threads=settings.workers,
        max_active_runs=settings.max_active_runs,
    )
