"""Launching an experiment's coordinator processes: the first coordinator (``start``,
``resume``) and a joined one (``join``), with their local worker and coordinator processes
(docs/design.md §1 and §6).

The command line (app/commands.py) resolves its options into :class:`LaunchSettings`; this
module opens the database or the Zenoh session, spawns processes, warms the kernels up and
runs the service loop until every run is finished or a stop is asked for.
"""

from __future__ import annotations

import logging
import shlex
import signal
import socket
import sys
import time
import uuid
from collections.abc import Callable

import typer

from bfc.common import run_protocol as rp
from bfc.common.cli_errors import EXIT_INTERRUPTED, EXIT_UNSAVED
from bfc.common.endpoints import DEFAULT_LISTEN
from bfc.common.errors import BfcError, ConfigurationError
from bfc.coordinator.app import preflight
from bfc.coordinator.app.launch_settings import LaunchSettings, service_settings
from bfc.coordinator.app.plan import NothingToDo
from bfc.coordinator.app.progress import ProgressDisplay, warm_up_with_status
from bfc.coordinator.app.provenance import provenance_record
from bfc.coordinator.service.loop import Coordinator
from bfc.coordinator.service.member import MemberSource, join
from bfc.coordinator.service.member_zenoh_edge import (
    FirstCoordinatorLink,
    find_experiment,
    first_coordinator_id,
    member_session,
)
from bfc.coordinator.service.remote_sink import RemoteStore
from bfc.coordinator.service.run_lending import LendingSource, RunLending
from bfc.coordinator.service.worker_processes import (
    LocalWorkers,
    MemberProcesses,
    connect_endpoint,
)
from bfc.coordinator.service.zenoh_edge import coordinator_config, open_session
from bfc.coordinator.store import unsaved
from bfc.coordinator.store.reads import recent_mean_score
from bfc.coordinator.store.results_store import ResultsStore, open_database
from bfc.coordinator.store.write_retry import DatabaseLockedError, DatabaseUnwritableError
from bfc.coordinator.store.writer_claim import WriterClaim
from bfc.coordinator.warm_up import warm_up

log = logging.getLogger("bfc.coordinator")

#: exit codes of ``start`` and ``resume``, as of every command (common/cli_errors.py, README
#: "Exit codes"): 0 every run completed (or nothing to do), 1 a run failed, 2 bad input (a bad
#: option, a port in use, a database served by another live coordinator, a damaged file), 3
#: stopped because the database could not be written (locked or full; the results so far are
#: kept, `resume` continues), 130 stopped by Ctrl-C or SIGTERM
EXIT_DATABASE_UNWRITABLE = EXIT_UNSAVED


def exit_with(launching: Callable[[], int]) -> None:
    """Exit with the code ``launching()`` returns; an error is one line, exit code 2 (3: the
    database could not be written; 0: there was nothing to do)."""
    try:
        code = launching()
    except NothingToDo as error:
        typer.echo(str(error), err=True)
        raise typer.Exit(0) from None
    except DatabaseUnwritableError as error:
        typer.echo(f"error: {error}; try again once it can be written", err=True)
        raise typer.Exit(EXIT_DATABASE_UNWRITABLE) from None
    except BfcError as error:
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(2) from None
    raise typer.Exit(code)


def launch_first(settings: LaunchSettings, prepare, code_version: str) -> int:
    """Run an experiment's first coordinator. ``prepare(store, begin)`` returns the ids
    of the runs to compute; it calls ``begin()`` (which records the experiment) before writing
    anything, or raises NothingToDo.

    The order matters to what a failure leaves behind: an existing file is checked (SQLite's
    quick_check: a damaged one is refused untouched), the database is opened, the owner
    claim taken (a database served by another live coordinator is refused here, untouched),
    the Zenoh port bound, and only then are runs written, so a port clash leaves no phantom
    run. From the moment runs exist, Ctrl-C (also while the kernels compile) marks every
    unfinished run ``interrupted`` and says how to continue; so does a database that stays
    unwritable (exit code 3), after keeping what it could not write beside it."""
    preflight.check_database(settings.db, settings.quiet)  # a damaged file: refused untouched
    # A short busy timeout keeps a reader's lock from stalling the service loop; a locked
    # flush keeps its rows and is retried (store/results_store.py).
    db = open_database(settings.db, busy_timeout_seconds=1.0)
    store = ResultsStore(db, new_experiment_id(), settings.max_unsaved_rows,
                         settings.db_wait_seconds)
    claim = WriterClaim(settings.db, store.experiment_id, command_line())
    try:
        taken_over = claim.acquire(db, settings.db_wait_seconds)
    except BaseException:
        db.close()
        raise
    store.writer_claim = claim
    try:
        if taken_over:
            typer.echo(taken_over, err=True)
            store.add_event("owner_taken_over", taken_over)
        _write_unsaved(settings, store)
        config = coordinator_config(settings.listen, settings.zenoh_config)
        preflight.warn_if_open(settings.listen, config)
        session = open_session(config, settings.listen)
    except BaseException:
        claim.release(db)
        db.close()
        raise

    def begin() -> None:
        store.create_experiment(command_line(), code_version, socket.gethostname(),
                                provenance_record())

    run_ids: list[int] = []
    try:
        planned = prepare(store, begin)
        # a study that decides its seeds plans (run ids, its seed decider)
        run_ids, grower = planned if isinstance(planned, tuple) else (planned, None)
        claim.set_experiment(db, store.experiment_id, settings.db_wait_seconds)
        store.flush_waiting()
        return _compute_runs(settings, session, store, run_ids, grower)
    except KeyboardInterrupt:  # before the stop handlers are installed (start-up, warm-up)
        if not run_ids:  # stopped while the runs were being set up
            if not store.interrupt_new_runs():
                typer.echo("stopped before any run was created", err=True)
                return EXIT_INTERRUPTED
        return _interrupted(settings, store, run_ids)
    except DatabaseUnwritableError as error:  # waited for it in vain: keep the rows beside it
        return _keep_unsaved(settings, store, run_ids, error)
    finally:
        session.close()
        claim.release(db)
        db.close()


def _write_unsaved(settings: LaunchSettings, store) -> None:
    """Write the rows a coordinator could not write (store/unsaved.py), if it left any."""
    said = unsaved.write_back(store, settings.db)
    if said:
        typer.echo(said, err=True)


def _interrupted(settings: LaunchSettings, store, run_ids: list[int]) -> int:
    """Mark the unfinished runs interrupted, write everything, say how to continue. When
    the store's bound on unsaved rows stopped the runs, exit code 3, else 130."""
    store.interrupt_unfinished(run_ids)
    if store.stop_reason is not None:
        store.add_event("stopped_unwritable", store.stop_reason)
    _flush_waiting(store)
    if store.stop_reason is not None:
        typer.echo(
            f"stopped: {store.stop_reason}. Every result is now in {settings.db}; unfinished "
            f"runs are checkpointed and interrupted; continue with `{resume_command(settings)}`",
            err=True,
        )
        return EXIT_DATABASE_UNWRITABLE
    typer.echo(
        f"stopped; results so far are in {settings.db}; continue with "
        f"`{resume_command(settings)}`",
        err=True,
    )
    return EXIT_INTERRUPTED


def resume_command(settings: LaunchSettings) -> str:
    """The command that continues these runs the same way: ``resume --db`` with the options
    that chose how this coordinator was reached (--listen when not the default, --zenoh-config);
    the others are stored with the experiment or are the user's to choose again."""
    words = ["bfc-coordinator", "resume", "--db", str(settings.db)]
    if settings.listen != DEFAULT_LISTEN:
        words += ["--listen", settings.listen]
    if settings.zenoh_config is not None:
        words += ["--zenoh-config", str(settings.zenoh_config)]
    return shlex.join(words)


def _flush_waiting(store) -> None:
    """``store.flush_waiting()``; a Ctrl-C while it waits ends the wait (its caller then
    keeps the rows beside the database)."""
    try:
        store.flush_waiting()
    except KeyboardInterrupt:
        raise DatabaseLockedError("stopped while waiting for the database") from None


def _keep_unsaved(settings: LaunchSettings, store, run_ids: list[int],
                  error: DatabaseUnwritableError) -> int:
    """The database stayed unwritable for the whole wait: keep what the store holds beside it
    (store/unsaved.py) for the next start or resume to write; exit code 3."""
    store.interrupt_unfinished(run_ids)
    typer.echo(unsaved.keep(store, settings.db, error, settings.db_wait_seconds,
                            resume_command(settings)), err=True)
    return EXIT_DATABASE_UNWRITABLE


def _compute_runs(settings: LaunchSettings, session, store, run_ids: list[int],
                  grower=None) -> int:
    """Compute the runs ``run_ids`` with this process's threads, its local workers and
    joined processes, showing progress; the exit code. ``grower``: a study's seed decider
    (seed_decider.py), which adds runs as comparisons need them."""
    experiment_id = store.experiment_id
    connect = connect_endpoint(settings.listen)
    workers = LocalWorkers(settings.worker_processes, connect, experiment_id,
                           settings.zenoh_config)
    members = MemberProcesses(settings.procs - 1, connect, experiment_id, settings)
    source = LendingSource(store, run_ids)
    source.grower = grower
    try:
        # Local processes import and load their kernels while this one loads its own.
        workers.start()
        members.start()
        warm_up_with_status(store.variants_of(run_ids), not settings.quiet,
                            store.domains_of(run_ids))
        display = ProgressDisplay(
            run_ids, sum(source.total.values()), source.baseline, enabled=not settings.quiet,
            experiment_id=experiment_id, listen=settings.listen, db_path=settings.db,
            # a mean over several arms (variants, grid settings) would mean nothing
            recent_score=((lambda: recent_mean_score(store.db, run_ids))
                          if store.arm_count(run_ids) <= 1 else None),
            paused=store.paused_text,
        )
        service = service_settings(settings)

        def on_progress(progress) -> None:
            workers.watch()
            members.watch()
            display.update(progress)

        lending = RunLending.with_settings(experiment_id, source, store, service)
        coordinator = Coordinator(session, experiment_id, source, store, service,
                                  on_progress=on_progress, lending=lending)
        previous = install_stop_handlers(coordinator.stop_requested.set)
        try:
            with display:
                completed = coordinator.run_until_done()
        except KeyboardInterrupt:  # a second Ctrl-C while stopping
            completed = False
        finally:
            restore_handlers(previous)
        run_ids = sorted(source.total)  # with the runs a study added
        if not completed:
            return _interrupted(settings, store, run_ids)
        _flush_waiting(store)
        _compact(store, settings.quiet)
        display.run_ids = sorted(set(run_ids) | getattr(grower, "study_ids", set()))
        display.summary(settings.db)
        if grower is not None and not settings.quiet:
            grower.summary(settings.db)
        failed = store.failed_ids(run_ids)
        if failed:
            typer.echo(
                f"error: run(s) {', '.join(map(str, failed))} failed; see the events "
                f"table of {settings.db}",
                err=True,
            )
            return 1
        return 0
    finally:
        members.stop()
        workers.stop()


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


def new_experiment_id() -> str:
    return "e" + uuid.uuid4().hex[:10]


def launch_joined(settings: LaunchSettings, connect: str, experiment: str | None) -> int:
    """Run a coordinator joined to the first one at ``connect``: lease runs, compute
    them on this process's threads, stream their results back. Returns when the experiment
    is finished (0) or on a stop (130; the runs held go back to the queue)."""
    session = _wait_for_first(connect, settings)
    try:
        experiment = experiment or find_experiment(session, connect)
        first = first_coordinator_id(session, connect)
        member_id, secret = join(session, experiment, first,
                                 on_wait=lambda: None if settings.quiet
                                 else typer.echo(f"asking to join experiment {experiment} "
                                                 f"at {connect} ...", err=True))
        source = MemberSource(session, experiment, member_id,
                              on_variant=lambda variant: warm_up([variant]), secret=secret,
                              first=first)
        run_rows_key = rp.key_run_rows(experiment)
        store = RemoteStore(FirstCoordinatorLink(session, experiment, first).asker(run_rows_key),
                            experiment, member_id, source)
        coordinator = Coordinator(session, experiment, source, store, service_settings(settings),
                                  member_id=member_id)
        if not settings.quiet:
            typer.echo(f"joined experiment {experiment} at {connect} as {member_id}",
                       err=True)
        store.on_quarantined = coordinator.stop_requested.set
        previous = install_stop_handlers(coordinator.stop_requested.set)
        try:
            completed = coordinator.run_until_done()
        finally:
            restore_handlers(previous)
        if not settings.quiet:
            typer.echo(f"{member_id}: {coordinator.completed_runs} run(s) completed here; "
                       + ("the experiment is finished" if completed else "stopped"), err=True)
        if store.quarantined is not None:
            typer.echo(f"error: the first coordinator refused this process: "
                       f"{store.quarantined}", err=True)
            return 2
        return 0 if completed else 130
    finally:
        session.close()


def _wait_for_first(connect: str, settings: LaunchSettings, timeout: float = 3600.0):
    """A session with the first coordinator at ``connect``, waiting for it to listen (a
    joined process may start first, or outlive a crash of the first until ``resume``)."""
    pause, until, said = 0.2, time.monotonic() + timeout, False
    while True:
        try:
            return member_session(connect, settings.zenoh_config)
        except ConfigurationError:
            if time.monotonic() > until:
                raise ConfigurationError(
                    f"no coordinator answered at {connect} for {timeout:.0f} s") from None
            if not said and not settings.quiet:
                typer.echo(f"waiting for a coordinator at {connect} ...", err=True)
            said = True
            time.sleep(pause)
            pause = min(5.0, pause * 1.5)


def install_stop_handlers(stop) -> dict[int, object]:
    previous = {}
    for number in (signal.SIGINT, signal.SIGTERM):
        previous[number] = signal.signal(number, lambda *_: stop())
    return previous


def restore_handlers(previous: dict[int, object]) -> None:
    for number, handler in previous.items():
        signal.signal(number, handler)


def command_line() -> str:
    return " ".join(sys.argv)
