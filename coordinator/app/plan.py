"""Which runs ``bfc-coordinator start`` and ``resume`` compute, of those the database has.

Results are deterministic functions of (configuration, seed), so a completed run of the same
configuration and seed is never recomputed: ``start`` skips it, and says so. An unfinished one
(running or interrupted) is continued from its checkpoint, as ``resume`` would. ``--again``
creates new runs regardless. ``resume`` continues every unfinished run, and with
``--retry-failed`` the failed ones too.
"""

from __future__ import annotations

from pathlib import Path

import typer

from bfc.common.errors import BfcError
from bfc.coordinator.run_records import RunConfig
from bfc.coordinator.store.run_config import sensing_name


class NothingToDo(BfcError):
    """Every asked-for run is already complete (or resume found no unfinished run)."""


def plan_runs(store, begin, configs: list[RunConfig], again: bool,
              code_version: str, quiet: bool) -> list[int]:
    """The ids of the runs to compute: the unfinished ones of the same configuration (marked
    running again), then new ones for the configurations never run."""
    fresh: list[RunConfig] = []
    continued: list[int] = []
    skipped: list[str] = []
    for config in configs:
        existing = [] if again else store.runs_like(config)
        completed = [run_id for run_id, status in existing if status == "completed"]
        unfinished = [run_id for run_id, status in existing
                      if status in ("running", "interrupted")]
        if completed:
            skipped.append(f"{config.variant} seed {config.seed} (run {completed[-1]})")
        elif unfinished:
            continued.append(unfinished[-1])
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
    if continued:
        done = store.generations_done(continued)
        labels = store.run_labels(continued)
        for run_id in continued:
            store.add_event("resumed", "from its latest checkpoint (start)", run_id=run_id)
            store.set_status(run_id, "running")
        if not quiet:
            typer.echo(
                "continuing unfinished run(s) of the same configuration: "
                + ", ".join(f"{labels[run_id][0]} seed {labels[run_id][1]} (run {run_id}, "
                            f"{done[run_id]} generations stored)" for run_id in continued),
                err=True,
            )
    return continued + store.create_runs(
        ((config, sensing_name(config.sensing)) for config in fresh), code_version)


def plan_resume(store, begin, db: Path, retry_failed: bool, quiet: bool) -> list[int]:
    """The ids of the runs ``resume`` serves: every unfinished one (and, with
    ``retry_failed``, every failed one), marked running again with an event each."""
    failed = store.failed_run_ids()
    revived = failed if retry_failed else []
    run_ids = sorted(set(store.unfinished_run_ids()) | set(revived))
    if not run_ids:
        hint = f" ({len(failed)} failed: --retry-failed continues them)" if failed else ""
        raise NothingToDo(f"every run in {db} is finished; nothing to resume{hint}")
    # The experiment keeps its id, so processes that joined it find it again.
    reused = store.experiment_of(run_ids[-1])
    if reused is None:
        begin()
    else:
        store.experiment_id = reused
    for run_id in run_ids:
        if run_id in revived:
            store.add_event("retried", "failed run revived by resume --retry-failed; it "
                            "continues from its latest checkpoint", run_id=run_id)
        else:
            store.add_event("resumed", "from its latest checkpoint", run_id=run_id)
        store.set_status(run_id, "running")
    if revived and not quiet:
        typer.echo(f"retrying failed run(s) {', '.join(map(str, revived))} from their latest "
                   "checkpoints", err=True)
    return run_ids
