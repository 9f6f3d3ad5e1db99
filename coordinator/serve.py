"""Serving runs until they end: what ``bfc-coordinator start`` and ``resume`` share.

The order matters to what a failure leaves behind: the database is opened, then the Zenoh port
is bound, and only then are rows written, so a port clash leaves no phantom run. From the
moment runs exist, Ctrl-C (also while the kernels compile) marks every unfinished run
``interrupted`` and says how to continue.
"""

from __future__ import annotations

import os
import signal
import socket
import sys
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import typer

from bfc.common.errors import BfcError


@dataclass(frozen=True)
class ServeSettings:
    workers: int
    worker_processes: int
    listen: str
    db: Path
    zenoh_config: Path | None
    deadline: float
    checkpoint_seconds: float
    quiet: bool


class NothingToDo(BfcError):
    """Every asked-for run is already complete (or resume found no unfinished run)."""


def exit_with(serve: Callable[[], int]) -> None:
    try:
        code = serve()
    except NothingToDo as error:
        typer.echo(str(error), err=True)
        raise typer.Exit(0) from None
    except BfcError as error:
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(2) from None
    raise typer.Exit(code)


def serve(settings: ServeSettings, make_runs, code_version: str) -> int:
    """``make_runs(store, begin)`` returns the runs to serve; it calls ``begin()`` (which
    records the experiment) before writing anything, or raises NothingToDo."""
    from bfc.coordinator.environment import environment_record
    from bfc.coordinator.service.transport import coordinator_config, open_session
    from bfc.coordinator.store.results_store import ResultsStore, open_database

    # A short busy timeout keeps a reader's lock from stalling the service loop; a locked
    # flush keeps its rows and is retried (store/results_store.py).
    db = open_database(settings.db, busy_timeout_seconds=1.0)
    try:
        session = open_session(
            coordinator_config(settings.listen, settings.zenoh_config), settings.listen
        )
    except BaseException:
        db.close()
        raise
    experiment_id = "e" + uuid.uuid4().hex[:10]
    store = ResultsStore(db, experiment_id)

    def begin() -> None:
        store.create_experiment(" ".join(sys.argv), code_version, socket.gethostname(),
                                environment_record())

    runs: list = []
    try:
        runs = make_runs(store, begin)
        store.flush()
        return _serve_runs(settings, session, store, experiment_id, runs)
    except KeyboardInterrupt:  # before the stop handlers are installed (start-up, warm-up)
        if not runs:  # stopped while the runs were being set up (their critics compile)
            if not store.interrupt_new_runs():
                typer.echo("stopped before any run was created", err=True)
                return 130
        return _interrupted(settings, store, runs)
    finally:
        session.close()
        db.close()


def _interrupted(settings: ServeSettings, store, runs) -> int:
    for run in runs:
        if not run.finished:
            store.set_status(run.run_id, "interrupted")
    store.flush()
    typer.echo(
        f"stopped; results so far are in {settings.db}; continue with "
        f"`bfc-coordinator resume --db {settings.db}`",
        err=True,
    )
    return 130


def _serve_runs(settings: ServeSettings, session, store, experiment_id: str, runs) -> int:
    from bfc.coordinator.progress import ProgressDisplay, warm_up_with_status
    from bfc.coordinator.service.loop import Coordinator
    from bfc.coordinator.service.options import ServiceOptions
    from bfc.coordinator.service.worker_processes import LocalWorkers, connect_endpoint
    from bfc.coordinator.store.final_state import Finaliser
    from bfc.coordinator.store.queries import recent_mean_score

    pool = LocalWorkers(
        settings.worker_processes, connect_endpoint(settings.listen), experiment_id
    )
    try:
        # The local workers import and load their rollout kernel while this process loads the
        # critics' and CEM's kernels: the two start-ups overlap instead of adding up.
        pool.start()
        warm_up_with_status([run.config.variant for run in runs], not settings.quiet)
        ids = [run.run_id for run in runs]
        display = ProgressDisplay(
            runs,
            enabled=not settings.quiet,
            experiment_id=experiment_id,
            listen=settings.listen,
            db_path=settings.db,
            recent_score=lambda: recent_mean_score(store.db, ids),
        )
        options = ServiceOptions(
            deadline_seconds=settings.deadline,
            checkpoint_seconds=settings.checkpoint_seconds,
            apply_threads=max(1, os.cpu_count() or 1),
            local_threads=settings.workers,
        )
        finaliser = Finaliser(runs, store)

        def on_progress(progress) -> None:
            pool.watch()
            finaliser.check()
            display.update(progress)

        coordinator = Coordinator(
            session, experiment_id, runs, store, options, on_progress=on_progress
        )
        previous = _install_stop_handlers(coordinator.stop_requested.set)
        try:
            with display:
                completed = coordinator.serve()
        except KeyboardInterrupt:  # a second Ctrl-C while stopping
            completed = False
        finally:
            _restore_handlers(previous)
        finaliser.check()
        if not completed:
            return _interrupted(settings, store, runs)
        store.flush()
        _compact(store, settings.quiet)
        display.summary(settings.db)
        failed = [run.run_id for run in runs if run.failed]
        if failed:
            typer.echo(
                f"error: run(s) {', '.join(map(str, failed))} failed; see the events "
                f"table of {settings.db}",
                err=True,
            )
            return 1
        return 0
    finally:
        pool.stop()


def _compact(store, quiet: bool) -> None:
    """Give back the space of the checkpoints the completed runs no longer need."""
    started = time.monotonic()
    before, after = store.compact()
    if not quiet and after < before:
        typer.echo(
            f"database compacted from {before / 1e6:.1f} MB to {after / 1e6:.1f} MB "
            f"(completed runs keep their final distributions, not their checkpoints) in "
            f"{time.monotonic() - started:.1f} s",
            err=True,
        )


def _install_stop_handlers(stop) -> dict[int, object]:
    previous = {}
    for number in (signal.SIGINT, signal.SIGTERM):
        previous[number] = signal.signal(number, lambda *_: stop())
    return previous


def _restore_handlers(previous: dict[int, object]) -> None:
    for number, handler in previous.items():
        signal.signal(number, handler)
