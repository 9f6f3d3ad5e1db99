"""Rebuild two runs from their configs, in lockstep, and name the first stage that differs.

A run is an exact function of its config (docs/method.md §5.4), so this code recomputes any
generation of it from generation 0 with the pure functions of coordinator/generation.py
(:func:`initial_state`, :func:`batch_for` and the pieces :func:`advance` is made of) and the
rollout every worker uses (common/batch_rollout.py). Both runs are stepped side by side and,
generation by generation, every stage is compared bit for bit, in the order they are computed
(docs/method.md §3.1, §3.2):

1. ``policies``: the training teams' policies (the batch's members of each population) and
   their episode seeds;
2. ``trajectories``: the training episodes (observations, moves, targets, rewards);
3. ``critic tables``: the tables after the generation's training (docs/method.md §4.2, §4.3);
   tables of different layouts (a plain table against an ensemble) are compared by the
   values of the policy critics' keys, what F averages;
4. ``critic fitness``: the fitness the critics give each policy of each team;
5. ``CEM state``: the distributions and populations after the update (docs/method.md §2);
6. ``logging team`` and 7. ``logging trajectory``: the logging episode of the generation,
   drawn from those populations in the next step's batch;
8. ``generation record``: the generation's row, as stored (docs/method.md §3.3).

The final evaluation (docs/method.md §5.3) has its own three: ``evaluation policies``,
``evaluation trajectories`` and ``evaluation record``.

Each rebuilt row is also checked against the run's stored row: a run whose stored rows this
code does not compute from its config (made by other code) is reported as such, and no stage is
named for it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from bfc.common.batch_rollout import roll_out
from bfc.common.protocol import Batch
from bfc.common.trajectories import Trajectories
from bfc.coordinator import generation as steps
from bfc.coordinator.critics import variant
from bfc.coordinator.critics.registry import NO_CRITIC, PLAIN, SINGLE_ENSEMBLE
from bfc.coordinator.critics.table_layouts import named_tables
from bfc.coordinator.results.diff_values import (
    EVALUATION_COLUMNS,
    ROW_COLUMNS,
    Difference,
    compare_arrays,
    compare_scalars,
    same_bits,
)
from bfc.coordinator.run_records import RunConfig

#: a generation's stages, in the order they are computed
STAGES = ("policies", "trajectories", "critic tables", "critic fitness", "CEM state",
          "logging team", "logging trajectory", "generation record")
#: the final evaluation's stages
EVALUATION_STAGES = ("evaluation policies", "evaluation trajectories", "evaluation record")

#: one compared value of a stage: (what, A's or B's array or scalar, axes of an array)
Part = tuple[str, Any, tuple[str, ...]]
_TEAM_POLICY_AXES = {"move": ("team", "rover", "observation", "move"),
                     "target": ("team", "rover", "observation", "target")}
_TRAJECTORY_AXES = ("team", "rover", "step")


def team_parts(batch: Batch, episodes: slice) -> list[Part]:
    """The policies of the batch's teams ``episodes`` (float32, as the batch carries them) and
    their episode seeds."""
    move_members = batch.move_members[episodes]
    target_members = batch.target_members[episodes]
    rovers = np.arange(move_members.shape[1])[None, :]
    return [
        ("move policies", batch.move_populations[rovers, move_members], _TEAM_POLICY_AXES["move"]),
        ("target policies", batch.target_populations[rovers, target_members],
         _TEAM_POLICY_AXES["target"]),
        ("episode seeds", batch.seeds[episodes], ("team",)),
    ]


def trajectory_parts(trajectories: Trajectories) -> list[Part]:
    return [
        ("observations", trajectories.obs, _TRAJECTORY_AXES),
        ("moves", trajectories.moves, _TRAJECTORY_AXES),
        ("targets", trajectories.targets, _TRAJECTORY_AXES),
        ("rewards", trajectories.rewards, ("team", "step")),
    ]


def value_tables(config: RunConfig, tables: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The values of the policy critics' keys, float64[rovers, keys] for "move" and "target":
    the table whose mean over a trajectory's keys is F (docs/method.md §4.2, §4.3)."""
    spec = variant(config.variant)
    if spec.kernel == NO_CRITIC:
        return {}
    named = named_tables(spec, config.parameters, tables)
    if spec.kernel == PLAIN:
        return {"move values": named["move_value"], "target values": named["target_value"]}
    prefix = "" if spec.kernel == SINGLE_ENSEMBLE else "_combined"
    return {"move values": named[f"move{prefix}.value"],
            "target values": named[f"target{prefix}.value"]}


@dataclass
class Step:
    """What one run computed in one step, to compare with the other run's."""

    stages: dict[str, list[Part]] = field(default_factory=dict)  #: stage -> its parts
    tables: dict[str, np.ndarray] | None = None  #: the trained tables (live; compare now)
    logged: int | None = None  #: the generation whose record this step made


class RunRebuild:
    """One run stepped from generation 0, stage by stage, its rows checked against the stored
    ones (generation -> row)."""

    def __init__(self, config: RunConfig, stored: dict[int, dict[str, Any]]) -> None:
        self.config = config
        self.state = steps.initial_state(config)
        self.stored = stored
        #: the first rebuilt row that is not the stored one: (generation, column, stored, rebuilt)
        self.mismatch: tuple[int, str, Any, Any] | None = None

    def step(self) -> Step:
        """Compute the next step exactly as :func:`~bfc.coordinator.generation.advance` does,
        keeping what each stage made."""
        config, state = self.config, self.state
        started = time.perf_counter()
        batch = steps.batch_for(config, state, "diff")
        trajectories = roll_out(batch, check_values=False)  # made by this process's CEM
        steps.check_episodes(config, state, trajectories, 0)
        out = Step()
        evaluation = None
        if steps.has_evaluation(config, state):
            count = config.evaluation_episodes
            episodes = trajectories.select(slice(0, count))
            evaluation = steps.evaluation_record(episodes)
            out.stages["evaluation policies"] = team_parts(batch, slice(0, count))
            out.stages["evaluation trajectories"] = trajectory_parts(episodes)
            out.stages["evaluation record"] = [
                (column, getattr(evaluation, column), ()) for column in EVALUATION_COLUMNS]
        if steps.has_logging(state):
            logging = trajectories.select(slice(-1, None))
            record = steps.generation_record(config, state, logging)
            out.logged = record.generation
            out.stages["logging team"] = team_parts(batch, slice(-1, None))
            out.stages["logging trajectory"] = trajectory_parts(logging)
            out.stages["generation record"] = [
                (column, getattr(record, column), ()) for column in ROW_COLUMNS]
            self._check(record)
        populations, pending = state.cem, None
        if steps.has_training(config, state):
            teams = slice(0, config.parameters.cem.teams)  # no evaluation in a training step
            training = trajectories.select(teams)
            out.stages["policies"] = team_parts(batch, teams)
            out.stages["trajectories"] = trajectory_parts(training)
            move_fitness, target_fitness = steps.train_critic(config, state, training)
            out.tables = state.critic
            out.stages["critic fitness"] = [
                ("move fitness", move_fitness, ("team", "rover")),
                ("target fitness", target_fitness, ("team", "rover"))]
            populations = steps.evolve(config, state, move_fitness, target_fitness)
            out.stages["CEM state"] = [
                ("move alpha", populations.move_alpha, ("rover", "observation", "move")),
                ("target alpha", populations.target_alpha, ("rover", "observation", "target")),
                ("move population", populations.move_policies,
                 ("rover", "member", "observation", "move")),
                ("target population", populations.target_policies,
                 ("rover", "member", "observation", "target"))]
            pending = steps.pending_statistics(config, state, training, move_fitness,
                                               target_fitness, started)
        self.state = replace(state, step=state.step + 1, cem=populations, pending=pending,
                             evaluation=evaluation or state.evaluation)
        return out

    def _check(self, record) -> None:
        row = self.stored.get(record.generation)
        if row is None or self.mismatch is not None:
            return
        for column in ROW_COLUMNS:
            if not same_bits(row[column], getattr(record, column)):
                self.mismatch = (record.generation, column, row[column],
                                 getattr(record, column))
                return


def compare_parts(stage: str, a: list[Part], b: list[Part]) -> list[Difference]:
    """Every part of the stage that differs (parts only one side has cannot be compared)."""
    found = []
    b_parts = {what: (value, axes) for what, value, axes in b}
    for what, value, axes in a:
        if what not in b_parts:
            found.append(Difference(stage, what, "present", "absent", None, "", 1, 1))
            continue
        other = b_parts[what][0]
        if isinstance(value, np.ndarray):
            difference = compare_arrays(stage, what, value, np.asarray(other), axes)
        else:
            difference = compare_scalars(stage, what, value, other)
        if difference is not None:
            found.append(difference)
    found += [Difference(stage, what, "absent", "present", None, "", 1, 1)
              for what, _, _ in b if what not in {part[0] for part in a}]
    return found


def _roots(tables: dict[str, np.ndarray]) -> list[np.ndarray]:
    """The arrays whose memory the tables view (the interleaved ensembles share one), once
    each, in the tables' order."""
    roots: dict[int, np.ndarray] = {}
    for name in sorted(tables):
        array = tables[name]
        while isinstance(array.base, np.ndarray):
            array = array.base
        roots.setdefault(id(array), array)
    return list(roots.values())


def _same_memory(tables_a: dict[str, np.ndarray], tables_b: dict[str, np.ndarray]) -> bool:
    """Whether two runs' tables of one layout hold the same bits: their memory compared as a
    whole (a few ms for 15 MB, where the tables' strided views take several times that)."""
    roots_a, roots_b = _roots(tables_a), _roots(tables_b)
    if len(roots_a) != len(roots_b) or any(
            a.shape != b.shape or a.dtype != b.dtype for a, b in
            zip(roots_a, roots_b, strict=True)):
        return all(compare_arrays("", name, tables_a[name], tables_b[name], ()) is None
                   for name in tables_a)
    return all(compare_arrays("", "", a, b, ()) is None
               for a, b in zip(roots_a, roots_b, strict=True))


def compare_tables(config_a: RunConfig, tables_a: dict, config_b: RunConfig,
                   tables_b: dict) -> list[Difference]:
    """The trained tables' differences: table by table when the two runs keep the same
    tables, else by :func:`value_tables`."""
    stage = "critic tables"
    same_layout = (variant(config_a.variant).kernel == variant(config_b.variant).kernel
                   and set(tables_a) == set(tables_b)
                   and all(tables_a[name].shape == tables_b[name].shape for name in tables_a))
    if same_layout:
        if _same_memory(tables_a, tables_b):
            return []
        named_a = named_tables(variant(config_a.variant), config_a.parameters, tables_a)
        named_b = named_tables(variant(config_b.variant), config_b.parameters, tables_b)
    else:
        named_a, named_b = value_tables(config_a, tables_a), value_tables(config_b, tables_b)
    axes = ("rover", "key", "sub-critic")  # one critic per rover
    return compare_parts(stage, [(name, array, axes) for name, array in named_a.items()],
                         [(name, array, axes) for name, array in named_b.items()])


@dataclass
class GenerationComparison:
    """Every stage of one generation (or of the final evaluation) of the two runs."""

    generation: int  #: the generation; the run's generation count for the evaluation
    evaluation: bool = False
    stages: dict[str, list[Difference]] = field(default_factory=dict)  #: empty list: equal

    def first(self) -> tuple[str, list[Difference]] | None:
        """The first stage, in computing order, with a difference."""
        for stage in (EVALUATION_STAGES if self.evaluation else STAGES):
            if self.stages.get(stage):
                return stage, self.stages[stage]
        return None


@dataclass
class RebuildResult:
    """What the lockstep rebuild found."""

    target: GenerationComparison | None  #: the asked-for generation, stage by stage
    earliest: GenerationComparison | None  #: the first generation with any difference
    steps: int  #: steps rebuilt per run
    #: per side ("A", "B"): the first stored row this code does not compute, (generation,
    #: column, stored, rebuilt)
    mismatches: dict[str, tuple[int, str, Any, Any]]


def rebuild(config_a: RunConfig, stored_a: dict[int, dict], config_b: RunConfig,
            stored_b: dict[int, dict], generation: int, evaluation: bool = False,
            progress: Callable[[int, int], None] | None = None) -> RebuildResult:
    """Step both runs from generation 0 to ``generation`` (or, with ``evaluation``, to the
    final evaluation after it), comparing every stage of every generation on the way."""
    runs = {"A": RunRebuild(config_a, stored_a), "B": RunRebuild(config_b, stored_b)}
    last_step = generation if evaluation else generation + 1
    building: dict[int, GenerationComparison] = {}
    target = earliest = None
    for step in range(last_step + 1):
        made = {side: run.step() for side, run in runs.items()}
        a, b = made["A"], made["B"]
        done = []
        if a.logged is not None and a.logged == b.logged:
            comparison = building.pop(a.logged, GenerationComparison(a.logged))
            for stage in STAGES[5:]:
                comparison.stages[stage] = compare_parts(stage, a.stages[stage], b.stages[stage])
            done.append(comparison)
        if "policies" in a.stages and "policies" in b.stages:
            comparison = GenerationComparison(step)
            for stage in STAGES[:5]:
                if stage == "critic tables":
                    comparison.stages[stage] = compare_tables(config_a, a.tables, config_b,
                                                              b.tables)
                else:
                    comparison.stages[stage] = compare_parts(stage, a.stages[stage],
                                                             b.stages[stage])
            building[step] = comparison
        if evaluation and step == last_step:
            comparison = GenerationComparison(step, evaluation=True)
            for stage in EVALUATION_STAGES:
                comparison.stages[stage] = compare_parts(stage, a.stages.get(stage, []),
                                                         b.stages.get(stage, []))
            done.append(comparison)
        for comparison in done:
            if earliest is None and comparison.first() is not None:
                earliest = comparison
            if comparison.generation == generation and comparison.evaluation == evaluation:
                target = comparison
        if progress is not None:
            progress(step + 1, last_step + 1)
        if any(run.mismatch is not None for run in runs.values()):
            break
    mismatches = {side: run.mismatch for side, run in runs.items() if run.mismatch is not None}
    return RebuildResult(target, earliest, step + 1, mismatches)


def _stage_rows(comparison: GenerationComparison) -> list[dict[str, Any]]:
    order = EVALUATION_STAGES if comparison.evaluation else STAGES
    return [{"stage": stage, "equal": not comparison.stages.get(stage),
             "differences": [difference.as_dict()
                             for difference in comparison.stages.get(stage, [])]}
            for stage in order]


def _first(comparison: GenerationComparison | None) -> dict[str, Any] | None:
    found = comparison.first() if comparison is not None else None
    if found is None:
        return None
    stage, differences = found
    return {"generation": comparison.generation, "evaluation": comparison.evaluation,
            "stage": stage, **differences[0].as_dict()}


def result_dict(result: RebuildResult, run_ids: dict[str, int]) -> dict[str, Any]:
    """The rebuild's findings as plain data (the diff's ``rebuild`` section); ``run_ids``:
    side -> run id, to name a run whose stored rows this code does not compute."""
    from bfc.coordinator.results.diff_values import value_text

    wrong = []
    for side, (generation, column, stored, rebuilt) in sorted(result.mismatches.items()):
        wrong.append({
            "side": side, "run_id": run_ids[side], "generation": generation, "column": column,
            "stored": value_text(stored), "computed": value_text(rebuilt),
            "message": f"run {run_ids[side]}'s stored rows are not what this code computes "
                       f"from its config: first differs at generation {generation} "
                       f"({column}: stored {value_text(stored)}, computed "
                       f"{value_text(rebuilt)})"})
    trusted = not wrong
    target = result.target if trusted else None
    return {
        "steps": result.steps,
        "stored_rows_not_computed": wrong,
        "generation": target.generation if target else None,
        "evaluation": target.evaluation if target else None,
        "stages": _stage_rows(target) if target else None,
        "first_stage": _first(target) if trusted else None,
        "earliest": _first(result.earliest) if trusted else None,
    }
