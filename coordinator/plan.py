"""What ``bfc-coordinator start`` does with runs the database already has.

Results are deterministic functions of (configuration, seed), so a completed run of the same
configuration and seed is never recomputed: it is skipped, and said so. An unfinished one
(running or interrupted) is continued from its checkpoint, as ``resume`` would. ``--again``
creates new runs regardless.
"""

from __future__ import annotations

import typer

from bfc.coordinator.records import RunConfig
from bfc.coordinator.serve import NothingToDo


def plan_runs(store, begin, configs: list[RunConfig], sensing: str, again: bool,
              code_version: str, quiet: bool) -> list:
    from bfc.coordinator.run import Run
    from bfc.coordinator.store.resume import load_unfinished_runs

    fresh: list[RunConfig] = []
    continued: set[int] = set()
    skipped: list[str] = []
    for config in configs:
        existing = [] if again else store.runs_like(config)
        completed = [run_id for run_id, status in existing if status == "completed"]
        unfinished = [run_id for run_id, status in existing
                      if status in ("running", "interrupted")]
        if completed:
            skipped.append(f"{config.variant} seed {config.seed} (run {completed[-1]})")
        elif unfinished:
            continued.add(unfinished[-1])
        else:
            fresh.append(config)
    if skipped:
        typer.echo(
            f"already completed with the same configuration, skipped (results are "
            f"deterministic; --again runs them anew): {', '.join(skipped)}",
            err=True,
        )
    if not fresh and not continued:
        raise NothingToDo("nothing to run: every asked-for run is already completed")
    begin()
    runs = []
    if continued:
        runs = load_unfinished_runs(store, only=continued)
        for run in runs:
            store.add_event("resumed", f"from step {run.step} (start)", run_id=run.run_id)
            store.set_status(run.run_id, "running")
        if not quiet:
            typer.echo(
                "continuing unfinished run(s) of the same configuration: "
                + ", ".join(f"{run.config.variant} seed {run.config.seed} (run {run.run_id}, "
                            f"from generation {run.generations_done})" for run in runs),
                err=True,
            )
    run_ids = store.create_runs(((config, sensing) for config in fresh), code_version)
    runs += [Run(run_id, config) for run_id, config in zip(run_ids, fresh, strict=True)]
    return runs
