"""``bfc-worker``: join a running coordinator from any machine (docs/design.md §5.2)."""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Annotated

import typer

from bfc.common.cli_errors import OneLineCommand
from bfc.common.endpoints import validate_endpoint
from bfc.common.errors import BfcError, ConfigurationError
from bfc.common.log_lines import WORKER_FILE_FORMAT, setup_logging
from bfc.common.version import examples, version_option
from bfc.workers.zenoh_edge import open_session, worker_config

app = typer.Typer(rich_markup_mode=None)
log = logging.getLogger("bfc.worker")
VersionOption = version_option("bfc-worker")


@app.command(cls=OneLineCommand,
             epilog=examples("bfc-worker --connect tcp/COORDINATOR_HOST:7447 --procs 8"))
def roll_out(
    connect: Annotated[
        str, typer.Option(help="Coordinator endpoint, e.g. tcp/HOST:7447.")
    ] = "tcp/127.0.0.1:7447",
    procs: Annotated[int, typer.Option(min=1, help="Worker processes to run.")] = 1,
    experiment: Annotated[
        str | None, typer.Option(help="Serve only this experiment id (default: discover).")
    ] = None,
    stay: Annotated[
        bool, typer.Option(help="Keep waiting for new work after a coordinator finishes.")
    ] = False,
    idle_exit: Annotated[
        float | None,
        typer.Option(min=0.0, help="Exit after this many seconds without a coordinator."),
    ] = None,
    zenoh_config: Annotated[
        Path | None, typer.Option(exists=True, dir_okay=False, help="Zenoh config (JSON5).")
    ] = None,
    quiet: Annotated[bool, typer.Option(help="Log warnings only.")] = False,
    verbose: Annotated[
        bool, typer.Option(help="Log details too (such as zenoh's full error texts).")
    ] = False,
    version: VersionOption = False,
    exit_with_parent: Annotated[
        bool, typer.Option(hidden=True, help="Exit when the parent process dies (local workers).")
    ] = False,
) -> None:
    """Roll out batches for a coordinator until it has no more work."""
    try:
        validate_endpoint(connect)
    except ConfigurationError as error:
        raise typer.BadParameter(str(error), param_hint="--connect") from None
    setup_logging(logging.DEBUG if verbose else logging.WARNING if quiet else logging.INFO,
                  WORKER_FILE_FORMAT)
    if procs > 1:
        raise typer.Exit(_supervise(procs))
    try:
        parent = os.getppid() if exit_with_parent else None
        _roll_out_in_this_process(connect, experiment, stay, idle_exit, zenoh_config, parent)
    except KeyboardInterrupt:  # during the warm-up, before the stop handlers are installed
        raise typer.Exit(130) from None
    except BfcError as error:
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(2) from None


def _roll_out_in_this_process(
    connect: str,
    experiment: str | None,
    stay: bool,
    idle_exit: float | None,
    zenoh_config: Path | None,
    parent_pid: int | None,
) -> None:
    # Imported here, not for --help: the worker's rollout code costs about 60 ms of the
    # start-up (python -X importtime).
    from bfc.workers.worker import Worker, WorkerSettings, warm_up

    warm_up()
    options = WorkerSettings(
        experiment=experiment,
        exit_on_stop=not stay,
        idle_exit_seconds=idle_exit,
        parent_pid=parent_pid,
    )
    session = _open_with_retry(worker_config(connect, zenoh_config), connect, idle_exit)
    worker = Worker(session, options)
    for number in (signal.SIGINT, signal.SIGTERM):
        signal.signal(number, lambda *_: worker.stop.set())
    try:
        worker.run()
    finally:
        session.close()
    log.info("worker %s done after %d batches", worker.worker_id, worker.batches_done)
    if worker.refusal is not None and experiment is not None:
        typer.echo(f"error: the coordinator of {experiment} refused this worker: "
                   f"{worker.refusal}", err=True)
        raise typer.Exit(2)


def _open_with_retry(config, connect: str, idle_exit: float | None):
    """Open the session, waiting for the coordinator to come up (it may start later)."""
    started = time.monotonic()
    delay = 0.2
    while True:
        try:
            return open_session(config, connect)
        except ConfigurationError as error:
            if idle_exit is not None and time.monotonic() - started > idle_exit:
                raise
            log.warning("no coordinator at %s yet (not started, or unreachable); "
                        "retrying in %.1f s", connect, delay)
            log.debug("zenoh said: %s", getattr(error, "detail", error))
            time.sleep(delay)
            delay = min(5.0, delay * 2)


def _supervise(procs: int) -> int:
    """Run ``procs`` single-process workers and wait for them; signals are passed on."""
    arguments = [a for a in sys.argv[1:]]
    if "--procs" in arguments:
        index = arguments.index("--procs")
        del arguments[index : index + 2]
    arguments = [a for a in arguments if not a.startswith("--procs=")]
    command = [sys.executable, "-m", "bfc.workers.cli", *arguments, "--procs", "1"]
    children = [subprocess.Popen(command, stdin=subprocess.DEVNULL) for _ in range(procs)]

    def forward(number: int, _frame: object) -> None:
        for child in children:
            if child.poll() is None:
                child.send_signal(number)

    signal.signal(signal.SIGINT, forward)
    signal.signal(signal.SIGTERM, forward)
    codes = [child.wait() for child in children]
    return max(codes, default=0)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
