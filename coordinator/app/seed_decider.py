"""The scheduler of a study that decides its seeds (docs/method.md §9; README "Studies that
decide how many seeds they need").

``start`` with a ``[decide]`` table plans ``start_seeds`` seeds of every arm
(:func:`plan_study`). From then on, after every flush of the first coordinator's loop, the
:class:`SeedDecider` reads the study's finished runs, works out each comparison's state with
the one function the results commands use (coordinator/results/decisions.py
``study_state``), records every newly evaluated round in the database (store/study_records.py)
and logs it, and adds the seeds that the comparisons still undecided need: ``add_seeds`` more
to both arms of each, up to ``max_seeds``. The loop ends when every comparison is decided or
at its last round, and no run is left.

What a study computes depends only on the runs' scores: a comparison is evaluated at its
rounds' seed counts only, over exactly the first n seeds, so the runs added, the decisions and
the seeds each took are the same whatever order the runs finish in, on however many
processes. A run of the same configuration and seed already completed in the database is used,
not computed again (determinism), as ``start`` does for a plain sweep.
"""

from __future__ import annotations

import logging
from dataclasses import replace

import typer

from bfc.coordinator.app.plan import NothingToDo, plan_resume
from bfc.coordinator.results.decisions import (
    Comparison,
    StudyDesign,
    finished,
    seeds_needed,
    study_state,
)
from bfc.coordinator.results.grouping import with_settings
from bfc.coordinator.results.sequences import UNDECIDED
from bfc.coordinator.run_records import RunConfig
from bfc.coordinator.store import study_records
from bfc.coordinator.store.run_config import config_from_json, config_to_json, sensing_name

log = logging.getLogger("bfc.coordinator")


class StudyDecided(NothingToDo):
    """Every comparison of the study is decided (or at its last round) with the runs the
    database has: nothing to compute."""


def describe(comparison: Comparison) -> str:
    """``bidi_ens_td_lambda > no_critic at 3 seeds: +4.27 (confidence sequence 3.10 to
    5.44)``, or ``undecided at 3 seeds: ...``."""
    point = comparison.last
    if point is None:
        return f"{comparison.arm.label} against {comparison.baseline.label}: no round yet"
    span = ("unbounded" if point.lower == float("-inf") else
            f"{point.lower:+.2f} to {point.upper:+.2f}")
    verdict = comparison.text()
    if comparison.state == UNDECIDED:
        verdict = f"{comparison.arm.label} against {comparison.baseline.label} undecided"
    return (f"{verdict} at {point.pairs} seeds: difference {point.mean:+.2f} (anytime-valid "
            f"95 % interval {span})") if point.mean is not None else verdict


class SeedDecider:
    """Adds the seeds that undecided comparisons need (the LendingSource's ``grower``)."""

    def __init__(self, store, design: StudyDesign, study_ids: set[int], code_version: str,
                 again: bool = False) -> None:
        self.store = store
        self.design = design
        self.study_ids = set(study_ids)
        self.code_version = code_version
        self.again = again
        self.comparisons: list[Comparison] = []
        self._logged: set[tuple[str, str, int]] = set()
        self._finished_seen = -1

    def state(self) -> list[Comparison]:
        """The study's comparisons now, from the runs the database holds."""
        runs = [run for run in with_settings(self.store.run_summaries(),
                                             self.store.run_configs())
                if run["run_id"] in self.study_ids]
        self.comparisons = study_state(runs, self.design)
        return self.comparisons

    def record(self) -> None:
        """Store each evaluated round not stored yet, and log each comparison's latest."""
        rows = []
        for comparison in self.comparisons:
            for point in comparison.points:
                key = (comparison.arm.label, comparison.baseline.label, point.pairs)
                rows.append({"arm": key[0], "baseline": key[1], "seeds": point.pairs,
                             "mean": point.mean, "lower": point.lower, "upper": point.upper,
                             "state": point.state})
            point = comparison.last
            if point is not None:
                key = (comparison.arm.label, comparison.baseline.label, point.pairs)
                if key not in self._logged:
                    self._logged.add(key)
                    log.info("study: %s", describe(comparison))
        study_records.add_decisions(self.store, rows)

    def missing_configs(self) -> list[RunConfig]:
        """The runs the comparisons need now and the study does not have: per arm, the seeds
        up to what its undecided comparisons need."""
        needed = seeds_needed(self.comparisons)
        groups = {id(group): group for comparison in self.comparisons
                  for group in (comparison.arm, comparison.baseline)}
        missing: list[RunConfig] = []
        configs = self.store.run_configs() if groups else {}  # (one read for every arm)
        for key, group in groups.items():
            have = {run["seed"] for run in group.runs if run["status"] != "failed"}
            template = config_from_json(configs[group.runs[0]["run_id"]])
            for seed in range(self.design.first_seed, self.design.first_seed + needed[key]):
                if seed not in have:
                    missing.append(replace(template, seed=seed))
        return missing

    def __call__(self) -> list[int]:
        """Read the study's finished runs; record and log new rounds; add the runs needed.
        The ids of the runs to compute that it added."""
        finished_now = sum(1 for _ in self.store.db.query(
            "select id from runs where status in ('completed', 'failed')"))
        if finished_now == self._finished_seen:
            return []  # no run finished since the last look: nothing can have changed
        self._finished_seen = finished_now
        self.state()
        self.record()
        return self.add(self.missing_configs())

    def add(self, configs: list[RunConfig]) -> list[int]:
        """The runs of ``configs``: a completed one of the same configuration is used as it
        is; an unfinished one continues; the others are created. The ids to compute."""
        compute: list[int] = []
        fresh: list[RunConfig] = []
        for config in configs:
            existing = [] if self.again else self.store.runs_like(config)
            completed = [run_id for run_id, status in existing if status == "completed"]
            unfinished = [run_id for run_id, status in existing
                          if status in ("running", "interrupted")]
            if completed:
                self.study_ids.add(completed[-1])
            elif unfinished:
                self.study_ids.add(unfinished[-1])
                self.store.set_status(unfinished[-1], "running")
                compute.append(unfinished[-1])
            else:
                fresh.append(config)
        if fresh:
            created = self.store.create_runs(
                ((config, sensing_name(config.sensing)) for config in fresh), self.code_version)
            self.study_ids.update(created)
            compute.extend(created)
            seeds = sorted({config.seed for config in fresh})
            log.info("study: %d run(s) added (seeds %s) for the comparisons still undecided",
                     len(created), ", ".join(map(str, seeds)))
        if configs and not compute:
            self._finished_seen = -1  # reused runs only: look again at once
            return self() or []
        return compute

    def done(self) -> bool:
        return bool(self.comparisons) and finished(self.comparisons)

    def summary(self, db_path) -> None:
        """The end of a study: each comparison's decision and seeds, and the runs it took
        against every arm at ``max_seeds``."""
        self.state()
        arms = {id(group) for comparison in self.comparisons
                for group in (comparison.arm, comparison.baseline)}
        fixed = len(arms) * self.design.max_seeds
        used = len(self.study_ids)
        typer.echo("study decisions (anytime-valid, docs/method.md §9):", err=True)
        for comparison in self.comparisons:
            typer.echo(f"  {describe(comparison)}", err=True)
        saved = f", {100 * (fixed - used) / fixed:.0f} % fewer" if fixed > used else ""
        typer.echo(f"  {used} runs, against {fixed} for {self.design.max_seeds} seeds of "
                   f"every arm{saved}", err=True)


def check_design(configs: list[RunConfig], design: StudyDesign) -> list[Comparison]:
    """The study's comparisons, from its first runs' configs, before anything is written;
    StudyDesignError (a bad baseline) names the fix."""
    runs = [{"run_id": index, "variant": config.variant, "seed": config.seed,
             "sensing": sensing_name(config.sensing), "generations_planned":
             config.generations, "status": "planned", "converged_score": None}
            for index, config in enumerate(configs)]
    texts = {index: config_to_json(config) for index, config in enumerate(configs)}
    return study_state(with_settings(runs, texts), design)


def plan_study(store, begin, configs: list[RunConfig], design: StudyDesign, again: bool,
               code_version: str, quiet: bool) -> tuple[list[int], SeedDecider]:
    """The runs ``start`` computes first for a study (the first ``start_seeds`` seeds of
    every arm; completed ones of the same configuration are used as they are), and its
    decider; StudyDecided if the database's runs already decide it."""
    decider = SeedDecider(store, design, set(), code_version, again)
    begin()
    study_records.save_design(store, design.as_json())
    run_ids = decider.add(configs)
    decider.state()
    more = decider.add(decider.missing_configs())
    run_ids = sorted(set(run_ids) | set(more))
    decider.record()
    if not run_ids:
        lines = "; ".join(describe(comparison) for comparison in decider.comparisons)
        raise StudyDecided(f"the study is decided with the runs the database has: {lines}")
    if not quiet:
        typer.echo(f"study: {len(decider.comparisons)} comparison(s), seed rounds "
                   f"{', '.join(map(str, design.rounds))}; {len(run_ids)} run(s) to compute "
                   "first", err=True)
    return run_ids, decider


def resume_study(store, begin, db, retry_failed: bool, quiet: bool,
                 code_version: str) -> list[int] | tuple[list[int], SeedDecider]:
    """``resume``: the unfinished runs (plan.plan_resume), and, when they belong to a study
    that decides its seeds (or every run is finished but the latest study still needs
    seeds), that study's decider, with the runs it adds now."""
    designs = store.study_designs()
    try:
        run_ids = plan_resume(store, begin, db, retry_failed, quiet)
    except NothingToDo:
        latest = [row["id"] for row in store.experiments() if row["id"] in designs]
        if not latest:
            raise
        run_ids = []
        store.experiment_id = latest[-1]
    if store.experiment_id not in designs:
        return run_ids
    design = StudyDesign.from_json(designs[store.experiment_id])
    own = {row["id"] for row in store.db.query(
        "select id from runs where experiment_id = ?", [store.experiment_id])}
    decider = SeedDecider(store, design, own, code_version)
    decider.state()
    run_ids = sorted(set(run_ids) | set(decider.add(decider.missing_configs())))
    decider.record()
    if not run_ids:
        lines = "; ".join(describe(comparison) for comparison in decider.comparisons)
        raise StudyDecided(f"every run in {db} is finished and the study is decided: {lines}")
    return run_ids, decider
