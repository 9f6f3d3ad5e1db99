"""``bfc-coordinator``: start (and later resume) experiments on this machine (DESIGN 5)."""

from __future__ import annotations

import logging
import subprocess
import sys
from pathlib import Path
from typing import Annotated

import typer

from bfc.common import endpoints
from bfc.common.constants import DEFAULT_GENERATIONS
from bfc.common.domain import SENSING_MODES
from bfc.common.endpoints import validate_endpoint
from bfc.common.errors import ConfigurationError
from bfc.coordinator import serving
from bfc.coordinator.critics import paper_variant_names, variant_names
from bfc.coordinator.critics.registry import unknown_variant_message
from bfc.coordinator.limits import DEFAULT_MAX_RUNS
from bfc.coordinator.serving import ServeSettings, exit_with
from bfc.coordinator.status_command import status

app = typer.Typer(
    help="Run the bootstrapped fitness critics experiment: coordinator with local workers.",
    no_args_is_help=True,
)
log = logging.getLogger("bfc.coordinator")
DEFAULT_LISTEN = endpoints.DEFAULT_LISTEN


def code_version() -> str:
    """The package version, plus the git commit when running from a checkout (``0.1.0+g1a2b3c4``,
    ``.dirty`` with uncommitted changes): stored with every experiment and run, so results can
    be traced to the code that made them."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        release = version("bfc")
    except PackageNotFoundError:
        release = "unknown"
    folder = Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(
            ["git", "-C", str(folder), "rev-parse", "--short", "HEAD"],
            capture_output=True, text=True, timeout=5, check=True,
        ).stdout.strip()
        changes = subprocess.run(
            ["git", "-C", str(folder), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True, text=True, timeout=5, check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return release  # not a checkout, or no git: the release is all we know
    return f"{release}+g{commit}" + (".dirty" if changes else "")


def version_callback(program: str):
    """A ``--version`` option for ``program`` (all three commands share it)."""

    def show(value: bool) -> None:
        if value:
            typer.echo(f"{program} {code_version()}")
            raise typer.Exit(0)

    return show


@app.callback()
def _main(
    version: Annotated[
        bool,
        typer.Option("--version", is_eager=True, callback=version_callback("bfc-coordinator"),
                     help="Print the version (release and git commit) and exit."),
    ] = False,
) -> None:
    """Run the bootstrapped fitness critics experiment: coordinator with local workers."""


def parse_variants(values: list[str]) -> list[str]:
    """``all`` (the paper's eleven Table 1 rows), ``extended`` (those and the variants not in the
    paper), names, or comma-separated names, in the given order, without repeats."""
    valid = variant_names()
    sets = {"all": paper_variant_names(), "extended": valid}
    chosen: list[str] = []
    for value in values:
        for name in (part.strip() for part in value.split(",")):
            if not name:
                continue
            names = sets.get(name, [name])
            for item in names:
                if item not in valid:
                    raise typer.BadParameter(
                        unknown_variant_message(item) + " (or all, extended)",
                        param_hint="--variant",
                    )
                if item not in chosen:
                    chosen.append(item)
    if not chosen:
        raise typer.BadParameter("give at least one variant", param_hint="--variant")
    return chosen


WorkersOption = Annotated[
    int | None,
    typer.Option(
        min=0,
        help="Local workers: rollout threads in this process (default: one per core; "
        "0: none, remote workers only).",
    ),
]
WorkerProcessesOption = Annotated[
    int,
    typer.Option(
        min=0,
        help="Also start this many bfc-worker processes here, connected over Zenoh like "
        "remote workers (to exercise that path on one machine; slower than --workers).",
    ),
]
ListenOption = Annotated[str, typer.Option(help="Zenoh endpoint to listen on.")]
DbOption = Annotated[Path, typer.Option(help="Results database (SQLite).")]
ZenohConfigOption = Annotated[
    Path | None,
    typer.Option(
        exists=True, dir_okay=False, help="Zenoh config file (JSON5); --listen is applied on top."
    ),
]
DeadlineOption = Annotated[
    float, typer.Option(min=0.1, help="Seconds before an unanswered batch is handed out again.")
]
CheckpointOption = Annotated[
    float,
    typer.Option(min=1.0, help="Seconds between checkpoints of each run (also saved on stop)."),
]
QuietOption = Annotated[bool, typer.Option(help="No progress display.")]
MaxUnsavedOption = Annotated[int, typer.Option(min=1, help=(
    "Rows kept in memory while the database cannot be written (locked, full); past them the "
    "coordinator stops cleanly, exit code 3."))]
DbWaitOption = Annotated[float, typer.Option(min=0.0, help=(
    "Seconds to wait for a database that cannot be written (at start, stop and end); then the "
    "rows not written are kept in DB.unsaved, exit code 3."))]


ProcsOption = Annotated[
    int | None,
    typer.Option(
        min=1,
        help="Coordinator processes on this machine: this one plus PROCS-1 joined ones, "
        "each computing its own runs (default: one per 6 cores).",
    ),
]
ApplyThreadsOption = Annotated[
    int | None,
    typer.Option(min=1, help="Threads that train critics and evolve policies, per process "
                 "(default: the cores divided among the processes)."),
]
MaxActiveOption = Annotated[
    int | None,
    typer.Option(min=1, help="Runs each process holds in memory at once; the others wait in "
                 "the database (default: 4 per thread, within half of the free memory)."),
]


def _settings(
    workers: int | None,
    worker_processes: int,
    listen: str,
    db: Path,
    zenoh_config: Path | None,
    deadline: float,
    checkpoint_seconds: float,
    quiet: bool,
    procs: int | None = 1,
    apply_threads: int | None = None,
    max_active_runs: int | None = None,
    max_unsaved_rows: int = serving.MAX_UNSAVED_ROWS,
    db_wait_seconds: float = serving.WAIT_SECONDS,
) -> ServeSettings:
    try:
        validate_endpoint(listen)
    except ConfigurationError as error:
        raise typer.BadParameter(str(error), param_hint="--listen") from None
    count = serving.cores()
    procs = serving.default_procs(count) if procs is None else procs
    share = max(1, count // procs)
    threads = share if apply_threads is None else apply_threads
    local_workers = share if workers is None else workers
    active = (serving.default_max_active_runs(threads + local_workers)
              if max_active_runs is None else max_active_runs)
    return ServeSettings(
        local_workers, worker_processes, listen, db, zenoh_config, deadline,
        checkpoint_seconds, quiet, procs=procs, apply_threads=threads, max_active_runs=active,
        max_unsaved_rows=max_unsaved_rows, db_wait_seconds=db_wait_seconds,
    )


@app.command()
def start(
    ctx: typer.Context,
    variant: Annotated[
        list[str] | None,
        typer.Option(
            help="Critic variant(s): a name, a comma-separated list, 'all' (the paper's 11 "
            "Table 1 rows) or 'extended' (those and the variants not in the paper: "
            + ", ".join(n for n in variant_names() if n not in paper_variant_names())
            + "). Repeatable; or `variant` in --config."
        ),
    ] = None,
    runs: Annotated[
        int, typer.Option(min=1, help="Runs per variant, seeds SEED..SEED+RUNS-1.")
    ] = 1,
    seed: Annotated[int, typer.Option(min=0, help="Root seed of the first run (< 2^63).")] = 0,
    generations: Annotated[
        int, typer.Option(min=1, help="Generations per run (docs/method.md §5: 6000).")
    ] = DEFAULT_GENERATIONS,
    sensing: Annotated[
        str, typer.Option(help=f"Sensing mode: {', '.join(SENSING_MODES)}.")
    ] = "published",
    evaluation_episodes: Annotated[
        int, typer.Option(min=0, help="Episodes of the final evaluation of each run "
                     "(docs/method.md §5).")
    ] = 100,
    config: Annotated[
        Path | None,
        typer.Option("--config", exists=True, dir_okay=False, help=(
            "Experiment file (TOML): these options, every parameter of docs/method.md §7 "
            "([domain], [cem], [critic]), [service] and a [grid] to sweep; options given here "
            "win over it.")),
    ] = None,
    assignments: Annotated[
        list[str] | None,
        typer.Option("--set", help="KEY=VALUE, e.g. cem.elites=10 or domain.coupling=3, on "
                     "top of --config and the defaults. Repeatable."),
    ] = None,
    print_config: Annotated[
        bool, typer.Option("--print-config", help="Print the full resolved configuration as "
                           "TOML and exit."),
    ] = False,
    workers: WorkersOption = None,
    worker_processes: WorkerProcessesOption = 0,
    listen: ListenOption = DEFAULT_LISTEN,
    db: DbOption = Path("results.db"),
    zenoh_config: ZenohConfigOption = None,
    deadline: DeadlineOption = 30.0,
    checkpoint_seconds: CheckpointOption = 300.0,
    procs: ProcsOption = None,
    apply_threads: ApplyThreadsOption = None,
    max_active_runs: MaxActiveOption = None,
    max_unsaved_rows: MaxUnsavedOption = serving.MAX_UNSAVED_ROWS,
    db_wait_seconds: DbWaitOption = serving.WAIT_SECONDS,
    quiet: QuietOption = False,
    again: Annotated[
        bool,
        typer.Option(help="Run every asked-for run anew, even those already in the database."),
    ] = False,
    max_runs: Annotated[int, typer.Option(min=1, help="Refuse more runs than this (grid "
                        "points x variants x runs); or [service] max_runs.")] = DEFAULT_MAX_RUNS,
) -> None:
    """Start runs and serve them until they complete (Ctrl-C stops cleanly, keeping results;
    `bfc-coordinator resume` continues). A run already completed in the database with the
    same configuration and seed is skipped (results are deterministic), an unfinished one is
    continued; --again runs them anew."""
    from bfc.coordinator.experiment_file import (
        ExperimentFileError,
        configs_of,
        printed,
        resolved,
    )

    try:
        settings, grid = resolved(config, assignments or [], _explicit_options(ctx),
                                  refuse_too_many=not print_config)
        if print_config:  # says how many runs, without making them
            typer.echo(printed(settings, grid, parse_variants), nl=False)
            raise typer.Exit(0)
        configs = configs_of(settings, grid, parse_variants)
    except ExperimentFileError as error:
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(2) from None
    service = {key[len("service."):]: value for key, value in settings.items()
               if key.startswith("service.")}
    db = Path(service["db"])
    serve_settings = _settings(
        service["workers"], service["worker_processes"], service["listen"], db,
        None if service["zenoh_config"] is None else Path(service["zenoh_config"]),
        float(service["deadline"]), float(service["checkpoint_seconds"]), service["quiet"],
        service["procs"], service["apply_threads"], service["max_active_runs"],
        max_unsaved_rows, db_wait_seconds,
    )
    _setup_logging(service["quiet"])

    def create(store, begin) -> list[int]:
        from bfc.coordinator.plan import plan_runs

        return plan_runs(store, begin, configs, service["again"], code_version(),
                         service["quiet"])

    exit_with(lambda: serving.serve_first(serve_settings, create, code_version()))


#: start's options that an experiment file holds too, and their keys there
_FILE_KEYS = {"variant": "variant", "runs": "runs", "seed": "seed",
              "generations": "generations", "sensing": "sensing",
              "evaluation_episodes": "evaluation_episodes", "workers": "service.workers",
              "worker_processes": "service.worker_processes", "listen": "service.listen",
              "db": "service.db", "zenoh_config": "service.zenoh_config",
              "deadline": "service.deadline", "checkpoint_seconds": "service.checkpoint_seconds",
              "procs": "service.procs", "apply_threads": "service.apply_threads",
              "max_active_runs": "service.max_active_runs", "quiet": "service.quiet",
              "again": "service.again", "max_runs": "service.max_runs"}


def _explicit_options(ctx: typer.Context) -> dict:
    """The options given on the command line, by their experiment-file keys."""
    given = {}
    for name, key in _FILE_KEYS.items():
        source = ctx.get_parameter_source(name)  # (typer's click or click's own enum)
        if getattr(source, "name", None) in ("COMMANDLINE", "ENVIRONMENT"):
            value = ctx.params[name]
            given[key] = str(value) if isinstance(value, Path) else value
    return given


@app.command()
def resume(
    workers: WorkersOption = None,
    worker_processes: WorkerProcessesOption = 0,
    listen: ListenOption = DEFAULT_LISTEN,
    db: DbOption = Path("results.db"),
    zenoh_config: ZenohConfigOption = None,
    deadline: DeadlineOption = 30.0,
    checkpoint_seconds: CheckpointOption = 300.0,
    procs: ProcsOption = None,
    apply_threads: ApplyThreadsOption = None,
    max_active_runs: MaxActiveOption = None,
    max_unsaved_rows: MaxUnsavedOption = serving.MAX_UNSAVED_ROWS,
    db_wait_seconds: DbWaitOption = serving.WAIT_SECONDS,
    retry_failed: Annotated[bool, typer.Option(help=(
        "Also continue the failed runs, from their latest checkpoint."))] = False,
    quiet: QuietOption = False,
) -> None:
    """Continue every unfinished run in the database from its last checkpoint; the results are
    identical to those of an uninterrupted run."""
    if not db.exists():
        raise typer.BadParameter(f"{db} does not exist", param_hint="--db")
    settings = _settings(
        workers, worker_processes, listen, db, zenoh_config, deadline, checkpoint_seconds, quiet,
        procs, apply_threads, max_active_runs, max_unsaved_rows, db_wait_seconds,
    )
    _setup_logging(quiet)

    def load(store, begin) -> list[int]:
        from bfc.coordinator.plan import plan_resume

        return plan_resume(store, begin, db, retry_failed, quiet)

    exit_with(lambda: serving.serve_first(settings, load, code_version()))


@app.command()
def join(
    connect: Annotated[str, typer.Option(help="The first coordinator's endpoint.")],
    experiment: Annotated[
        str | None, typer.Option(help="Experiment id (default: the one served at --connect).")
    ] = None,
    workers: WorkersOption = None,
    apply_threads: ApplyThreadsOption = None,
    max_active_runs: MaxActiveOption = None,
    zenoh_config: ZenohConfigOption = None,
    deadline: DeadlineOption = 30.0,
    checkpoint_seconds: CheckpointOption = 300.0,
    quiet: QuietOption = False,
) -> None:
    """Join a running experiment from any machine: lease runs from its first coordinator,
    compute them here, and send every result back to its database."""
    try:
        validate_endpoint(connect)
    except ConfigurationError as error:
        raise typer.BadParameter(str(error), param_hint="--connect") from None
    settings = _settings(workers, 0, connect, Path("-"), zenoh_config, deadline,
                         checkpoint_seconds, quiet, 1, apply_threads, max_active_runs)
    _setup_logging(quiet)
    exit_with(lambda: serving.serve_joined(settings, connect, experiment))


def _setup_logging(quiet: bool) -> None:
    logging.basicConfig(
        level=logging.WARNING if quiet else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )


app.command()(status)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
