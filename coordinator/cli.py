"""``bfc-coordinator``: start (and later resume) experiments on this machine (DESIGN 5)."""

from __future__ import annotations

import logging
import os
import signal
import socket
import sys
import uuid
from pathlib import Path
from typing import Annotated

import typer

from common.constants import DEFAULT_GENERATIONS
from common.domain import SENSING_MODES, sensing_code
from common.endpoints import validate_endpoint
from common.errors import BfcError, ConfigurationError
from coordinator.critics import variant_names
from coordinator.progress import ProgressDisplay
from coordinator.records import RunConfig

app = typer.Typer(
    help="Run the bootstrapped fitness critics experiment: coordinator with local workers.",
    no_args_is_help=True,
    add_completion=False,
)
log = logging.getLogger("bfc.coordinator")
DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


def code_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("bfc")
    except PackageNotFoundError:
        return "unknown"


def parse_variants(values: list[str]) -> list[str]:
    """``all``, names, or comma-separated names, in the given order, without repeats."""
    valid = variant_names()
    chosen: list[str] = []
    for value in values:
        for name in (part.strip() for part in value.split(",")):
            if not name:
                continue
            names = valid if name == "all" else [name]
            for item in names:
                if item not in valid:
                    raise typer.BadParameter(
                        f"unknown variant {item!r}; valid variants: all, {', '.join(valid)}",
                        param_hint="--variant",
                    )
                if item not in chosen:
                    chosen.append(item)
    if not chosen:
        raise typer.BadParameter("give at least one variant", param_hint="--variant")
    return chosen


@app.command()
def start(
    variant: Annotated[
        list[str],
        typer.Option(
            help="Critic variant(s): a name, a comma-separated list, or 'all'. Repeatable."
        ),
    ],
    runs: Annotated[
        int, typer.Option(min=1, help="Runs per variant, seeds SEED..SEED+RUNS-1.")
    ] = 1,
    seed: Annotated[int, typer.Option(min=0, help="Root seed of the first run.")] = 0,
    generations: Annotated[
        int, typer.Option(min=1, help="Generations per run (SPEC 5: 6000).")
    ] = DEFAULT_GENERATIONS,
    sensing: Annotated[
        str, typer.Option(help=f"Sensing mode: {', '.join(SENSING_MODES)}.")
    ] = "published",
    workers: Annotated[
        int | None,
        typer.Option(
            min=0,
            help="Local worker processes (default: one per core; 0: none, remote workers only).",
        ),
    ] = None,
    listen: Annotated[str, typer.Option(help="Zenoh endpoint to listen on.")] = DEFAULT_LISTEN,
    db: Annotated[Path, typer.Option(help="Results database (SQLite).")] = Path("results.db"),
    zenoh_config: Annotated[
        Path | None,
        typer.Option(
            exists=True,
            dir_okay=False,
            help="Zenoh config file (JSON5); --listen is applied on top.",
        ),
    ] = None,
    deadline: Annotated[
        float, typer.Option(min=0.1, help="Seconds before an unanswered batch is re-issued.")
    ] = 30.0,
    quiet: Annotated[bool, typer.Option(help="No progress display.")] = False,
) -> None:
    """Start runs and serve them until they complete (Ctrl-C stops cleanly, keeping results)."""
    variants = parse_variants(variant)
    try:
        sensing_value = sensing_code(sensing)
    except ConfigurationError as error:
        raise typer.BadParameter(str(error), param_hint="--sensing") from None
    try:
        validate_endpoint(listen)
    except ConfigurationError as error:
        raise typer.BadParameter(str(error), param_hint="--listen") from None
    local_workers = (os.cpu_count() or 1) if workers is None else workers
    configs = [
        RunConfig(variant=name, seed=seed + offset, sensing=sensing_value, generations=generations)
        for name in variants
        for offset in range(runs)
    ]
    _setup_logging(quiet)
    try:
        code = _serve_new(
            configs, sensing, local_workers, listen, db, zenoh_config, deadline, quiet
        )
    except BfcError as error:
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(2) from None
    raise typer.Exit(code)


def _serve_new(
    configs: list[RunConfig],
    sensing_name: str,
    local_workers: int,
    listen: str,
    db_path: Path,
    zenoh_config: Path | None,
    deadline: float,
    quiet: bool,
) -> int:
    from coordinator.local_workers import LocalWorkers, connect_endpoint
    from coordinator.run import Run
    from coordinator.service import Coordinator, ServiceOptions
    from coordinator.storage import ResultsStore, open_database
    from coordinator.transport import coordinator_config, open_session

    # A short busy timeout keeps a reader's lock from stalling the service loop; a locked
    # flush keeps its rows and is retried (coordinator/storage.py).
    db = open_database(db_path, busy_timeout_seconds=1.0)
    experiment_id = "e" + uuid.uuid4().hex[:10]
    store = ResultsStore(db, experiment_id)
    session = open_session(coordinator_config(listen, zenoh_config), listen)
    pool = LocalWorkers(local_workers, connect_endpoint(listen), experiment_id)
    try:
        store.create_experiment(" ".join(sys.argv), code_version(), socket.gethostname())
        run_ids = store.create_runs(((c, sensing_name) for c in configs), code_version())
        runs = [Run(run_id, config) for run_id, config in zip(run_ids, configs, strict=True)]
        pool.start()
        display = ProgressDisplay(
            runs, enabled=not quiet, experiment_id=experiment_id, listen=listen, db_path=db_path
        )
        coordinator = Coordinator(
            session,
            experiment_id,
            runs,
            store,
            ServiceOptions(deadline_seconds=deadline),
            on_progress=lambda progress: (pool.watch(), display.update(progress)),
        )
        previous = _install_stop_handlers(coordinator.stop_requested.set)
        try:
            with display:
                completed = coordinator.serve()
        finally:
            _restore_handlers(previous)
        if not completed:
            for run in runs:
                if not run.finished:
                    store.set_status(run.run_id, "interrupted")
            store.flush()
            typer.echo(f"stopped; results so far are in {db_path}", err=True)
            return 130
        store.flush()
        display.summary(db_path)
        return 0
    finally:
        pool.stop()
        session.close()
        db.close()


@app.command()
def status(
    connect: Annotated[str, typer.Option(help="Coordinator endpoint.")] = DEFAULT_LISTEN,
    timeout: Annotated[float, typer.Option(min=0.1, help="Seconds to wait.")] = 3.0,
) -> None:
    """Ask a running coordinator for its progress."""
    from coordinator.transport import query_status

    try:
        validate_endpoint(connect)
    except ConfigurationError as error:
        raise typer.BadParameter(str(error), param_hint="--connect") from None
    try:
        answers = query_status(connect, timeout)
    except ConfigurationError as error:
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(1) from None
    found = bool(answers)
    for body in answers:
        runs_list = body.get("runs", [])
        done = sum(run[1] for run in runs_list)
        total = sum(run[2] for run in runs_list)
        typer.echo(
            f"experiment {body['exp']}: {len(runs_list)} run(s), "
            f"{done}/{total} generations, {body.get('workers', 0)} worker(s)"
        )
        for run_id, run_done, run_total in runs_list:
            typer.echo(f"  run {run_id}: {run_done}/{run_total}")
    if not found:
        typer.echo(f"no coordinator answered at {connect}", err=True)
        raise typer.Exit(1)


def _install_stop_handlers(stop) -> dict[int, object]:
    previous = {}
    for number in (signal.SIGINT, signal.SIGTERM):
        previous[number] = signal.signal(number, lambda *_: stop())
    return previous


def _restore_handlers(previous: dict[int, object]) -> None:
    for number, handler in previous.items():
        signal.signal(number, handler)


def _setup_logging(quiet: bool) -> None:
    logging.basicConfig(
        level=logging.WARNING if quiet else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )


def main() -> None:
    app()


if __name__ == "__main__":
    main()
