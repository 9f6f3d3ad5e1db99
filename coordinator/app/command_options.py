"""The options that ``bfc-coordinator start``, ``resume`` and ``join`` share, each declared
once: its type, checks and help (the ``Annotated`` type) and its default, as a field of
:class:`LaunchOptions`. A command names the ones it offers with :func:`with_launch_options`
and receives them as one ``options`` object; the ones it does not offer keep their defaults.
"""

from __future__ import annotations

import functools
import inspect
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Annotated, get_type_hints

import typer

from bfc.common.endpoints import DEFAULT_LISTEN
from bfc.coordinator.store.write_retry import MAX_UNSAVED_ROWS, WAIT_SECONDS

Workers = Annotated[int | None, typer.Option(min=0, help=(
    "Local workers: rollout threads in this process (default: one per core; "
    "0: none, remote workers only)."))]
WorkerProcesses = Annotated[int, typer.Option(min=0, help=(
    "Also start this many bfc-worker processes here, connected over Zenoh like "
    "remote workers (to exercise that path on one machine; slower than --workers)."))]
Listen = Annotated[str, typer.Option(help="Zenoh endpoint to listen on.")]
Db = Annotated[Path, typer.Option(help="Results database (SQLite).")]
ZenohConfig = Annotated[Path | None, typer.Option(
    exists=True, dir_okay=False, help="Zenoh config file (JSON5); --listen is applied on top.")]
#: join's --zenoh-config: join has no --listen; its --connect is applied on top
JoinZenohConfig = Annotated[Path | None, typer.Option(
    exists=True, dir_okay=False, help="Zenoh config file (JSON5); --connect is applied on top.")]
Deadline = Annotated[float, typer.Option(
    min=0.1, help="Seconds before an unanswered batch is handed out again.")]
CheckpointSeconds = Annotated[float, typer.Option(
    min=1.0, help="Seconds between checkpoints of each run (also saved on stop).")]
Procs = Annotated[int | None, typer.Option(min=1, help=(
    "Coordinator processes on this machine: this one plus PROCS-1 joined ones, "
    "each computing its own runs (default: one per 6 cores)."))]
ApplyThreads = Annotated[int | None, typer.Option(min=1, help=(
    "Threads that train critics and evolve policies, per process "
    "(default: the cores divided among the processes)."))]
MaxActiveRuns = Annotated[int | None, typer.Option(min=1, help=(
    "Runs each process holds in memory at once; the others wait in "
    "the database (default: 4 per thread, within half of the free memory)."))]
MaxUnsavedRows = Annotated[int, typer.Option(min=1, help=(
    "Rows kept in memory while the database cannot be written (locked, full); past them the "
    "coordinator stops cleanly, exit code 3."))]
DbWaitSeconds = Annotated[float, typer.Option(min=0.0, help=(
    "Seconds to wait for a database that cannot be written (at start, stop and end); then the "
    "rows not written are kept in DB.unsaved, exit code 3."))]
Quiet = Annotated[bool, typer.Option(help="No progress display.")]


@dataclass(frozen=True)
class LaunchOptions:
    """The shared options as given (``None``: chosen for this machine at launch,
    app/launch_settings.py), in the order the commands' help lists them."""

    workers: Workers = None
    worker_processes: WorkerProcesses = 0
    listen: Listen = DEFAULT_LISTEN
    db: Db = Path("results.db")
    zenoh_config: ZenohConfig = None
    deadline: Deadline = 30.0
    checkpoint_seconds: CheckpointSeconds = 300.0
    procs: Procs = None
    apply_threads: ApplyThreads = None
    max_active_runs: MaxActiveRuns = None
    max_unsaved_rows: MaxUnsavedRows = MAX_UNSAVED_ROWS
    db_wait_seconds: DbWaitSeconds = WAIT_SECONDS
    quiet: Quiet = False


#: every shared option, in LaunchOptions' order
ALL = tuple(item.name for item in fields(LaunchOptions))
#: the default of a command's ``options`` parameter (with_launch_options puts the options
#: themselves in its place)
SHARED = LaunchOptions()


def with_launch_options(*names: str, **own_types):
    """Decorate a command whose parameter ``options`` stands for the shared options ``names``
    (in LaunchOptions' order): typer sees each as an option of its own at that place, and
    the command gets them, the others at their defaults, as one LaunchOptions.
    ``own_types`` gives one of them this command's own type (its own help)."""
    unknown = (set(names) | set(own_types)) - set(ALL)
    assert not unknown, f"not shared options: {sorted(unknown)}"
    offered = [name for name in ALL if name in names]
    types = get_type_hints(LaunchOptions, include_extras=True) | own_types
    defaults = {item.name: item.default for item in fields(LaunchOptions)}

    def decorate(command):
        own_types = get_type_hints(command, include_extras=True)
        parameters = []
        for parameter in inspect.signature(command).parameters.values():
            if parameter.name == "options":
                parameters += [inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY,
                                                 default=defaults[name], annotation=types[name])
                               for name in offered]
            else:
                parameters.append(parameter.replace(
                    kind=inspect.Parameter.KEYWORD_ONLY,
                    annotation=own_types.get(parameter.name, parameter.annotation)))

        @functools.wraps(command)
        def run(**given):
            options = LaunchOptions(**{name: given.pop(name) for name in offered})
            return command(options=options, **given)

        run.__signature__ = inspect.Signature(parameters)
        run.__annotations__ = {parameter.name: parameter.annotation for parameter in parameters}
        return run

    return decorate
