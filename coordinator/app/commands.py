"""``bfc-coordinator``: start, resume and join experiments, and ask one for its status
(docs/design.md §5.1). The options ``start``, ``resume`` and ``join`` share are declared once, in
app/command_options.py; the launch itself is app/launch.py."""

from __future__ import annotations

import logging
from dataclasses import asdict, replace
from pathlib import Path
from typing import Annotated

import typer

from bfc.common.cli_errors import OneLineGroup
from bfc.common.constants import DEFAULT_GENERATIONS
from bfc.common.domain import SENSING_MODES
from bfc.common.endpoints import validate_endpoint
from bfc.common.errors import ConfigurationError
from bfc.common.log_lines import setup_logging
from bfc.common.version import code_version, examples, version_option
from bfc.coordinator.app import decide_settings
from bfc.coordinator.app.command_options import (
    ALL,
    SHARED,
    JoinZenohConfig,
    LaunchOptions,
    with_launch_options,
)
from bfc.coordinator.app.experiment_file import (
    ExperimentFileError,
    configs_of,
    printed,
    resolved,
)
from bfc.coordinator.app.launch_settings import LaunchSettings, resolve_launch_settings
from bfc.coordinator.app.limits import DEFAULT_MAX_RUNS
from bfc.coordinator.app.plan import plan_runs
from bfc.coordinator.app.status_command import status
from bfc.coordinator.critics import paper_variant_names, variant_names

app = typer.Typer(
    help="Run the bootstrapped fitness critics experiment: coordinator with local workers.",
    no_args_is_help=True,
    rich_markup_mode=None,
    cls=OneLineGroup,
)
log = logging.getLogger("bfc.coordinator")
VersionOption = version_option("bfc-coordinator")


@app.callback()
def _main(version: VersionOption = False) -> None:
    """Run the bootstrapped fitness critics experiment: coordinator with local workers."""


def _launch(launching):
    """Run ``launching(launch)``, with app/launch.py imported only now: it loads the service
    loop, the store and the progress display (about 200 ms of the start-up, measured with
    ``python -X importtime``), which ``bfc-coordinator --help`` and ``status`` do not need."""
    from bfc.coordinator.app import launch

    launch.exit_with(lambda: launching(launch))


@app.command(epilog=examples("bfc-coordinator start --variant all --runs 10 --db table1.db",
                             "bfc-coordinator start --config deploy/examples/coupling-study.toml"))
@with_launch_options(*ALL)
def start(
    ctx: typer.Context,
    variant: Annotated[
        list[str] | None,
        typer.Option(
            metavar="NAME",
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
        typer.Option("--set", metavar="KEY=VALUE", help="KEY=VALUE, e.g. cem.elites=10 or "
                     "domain.coupling=3, on top of --config and the defaults. Repeatable."),
    ] = None,
    print_config: Annotated[
        bool, typer.Option("--print-config", help="Print the full resolved configuration as "
                           "TOML and exit."),
    ] = False,
    options: LaunchOptions = SHARED,
    again: Annotated[
        bool,
        typer.Option(help="Run every asked-for run anew, even those in the database."),
    ] = False,
    max_runs: Annotated[int, typer.Option(min=1, help="Refuse more runs than this (grid "
                        "points x variants x runs); or [service] max_runs.")] = DEFAULT_MAX_RUNS,
) -> None:
    """Start runs and serve them until they complete.

    Ctrl-C stops cleanly, keeping results; `bfc-coordinator resume` continues. A run already
    completed in the database with the same configuration and seed is skipped (results are
    deterministic), an unfinished one is continued; --again runs them anew."""
    try:
        experiment, grid = resolved(config, assignments or [], _explicit_options(ctx),
                                    refuse_too_many=not print_config)
        design = decide_settings.design_of(experiment) if decide_settings.enabled(
            experiment) else None
        if design is not None:  # its baseline must make comparisons of its arms
            from bfc.coordinator.app.seed_decider import check_design

            check_design(configs_of(experiment, grid), design)
        if print_config:  # says how many runs, without making them
            typer.echo(printed(experiment, grid), nl=False)
            raise typer.Exit(0)
        configs = configs_of(experiment, grid)
    except (ExperimentFileError, ValueError) as error:  # (StudyDesignError: a ValueError)
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(2) from None
    service = {key[len("service."):]: value for key, value in experiment.items()
               if key.startswith("service.")}
    settings = resolve_launch_settings(asdict(options), service)
    _setup_logging(settings.quiet)

    def create(store, begin) -> list[int] | tuple:
        if design is not None:  # a study that decides its seeds: (run ids, its decider)
            from bfc.coordinator.app.seed_decider import plan_study

            return plan_study(store, begin, configs, design, service["again"],
                              code_version(), settings.quiet)
        return plan_runs(store, begin, configs, service["again"], code_version(),
                         settings.quiet)

    _launch(lambda launch: launch.launch_first(settings, create, code_version()))


#: start's options that an experiment file holds too, and their keys there
_FILE_KEYS = {"variant": "variant", "runs": "runs", "seed": "seed",
              "generations": "generations", "sensing": "sensing",
              "evaluation_episodes": "evaluation_episodes", "again": "service.again",
              "max_runs": "service.max_runs"} | {
    name: f"service.{name}" for name in ALL if name not in ("max_unsaved_rows", "db_wait_seconds")}


def _explicit_options(ctx: typer.Context) -> dict:
    """The options given on the command line, by their experiment-file keys."""
    given = {}
    for name, key in _FILE_KEYS.items():
        source = ctx.get_parameter_source(name)  # (typer's click or click's own enum)
        if getattr(source, "name", None) in ("COMMANDLINE", "ENVIRONMENT"):
            value = ctx.params[name]
            given[key] = str(value) if isinstance(value, Path) else value
    return given


@app.command(epilog=examples("bfc-coordinator resume --db results.db"))
@with_launch_options(*ALL)
def resume(
    options: LaunchOptions = SHARED,
    retry_failed: Annotated[bool, typer.Option(help=(
        "Continue failed runs too (from their last checkpoint)."))] = False,
) -> None:
    """Continue every unfinished run in the database.

    Each continues from its last checkpoint; the results are identical to those of an
    uninterrupted run."""
    if not options.db.exists():
        raise typer.BadParameter(f"{options.db} does not exist", param_hint="--db")
    settings = resolve_launch_settings(asdict(options))
    _setup_logging(settings.quiet)

    def load(store, begin) -> list[int] | tuple:
        # (a study that decides its seeds continues deciding: seed_decider.py)
        from bfc.coordinator.app.seed_decider import resume_study

        return resume_study(store, begin, settings.db, retry_failed, settings.quiet,
                            code_version())

    _launch(lambda launch: launch.launch_first(settings, load, code_version()))


@app.command(epilog=examples("bfc-coordinator join --connect tcp/COORDINATOR_HOST:7447"))
@with_launch_options("workers", "apply_threads", "max_active_runs", "zenoh_config", "deadline",
                     "checkpoint_seconds", "quiet", zenoh_config=JoinZenohConfig)
def join(
    connect: Annotated[str, typer.Option(help="The first coordinator's endpoint.")],
    experiment: Annotated[
        str | None, typer.Option(help="Experiment id (default: the one served at --connect).")
    ] = None,
    options: LaunchOptions = SHARED,
) -> None:
    """Join a running experiment from any machine.

    Lease runs from the experiment's first coordinator, compute them here, and send every
    result back to its database."""
    try:
        validate_endpoint(connect)
    except ConfigurationError as error:
        raise typer.BadParameter(str(error), param_hint="--connect") from None
    settings: LaunchSettings = resolve_launch_settings(
        asdict(replace(options, listen=connect, db=Path("-"), procs=1)))
    _setup_logging(settings.quiet)
    _launch(lambda launch: launch.launch_joined(settings, connect, experiment))


def _setup_logging(quiet: bool) -> None:
    setup_logging(logging.WARNING if quiet else logging.INFO)


app.command(epilog=examples("bfc-coordinator status --connect tcp/127.0.0.1:7447",
                            "bfc-coordinator status --json"))(status)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
