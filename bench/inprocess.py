"""Per-generation cost of every variant, in one process, split into its pieces.

The bench drives a run's state (coordinator/run_state.py) through one *step* (one batch: the
50 training episodes of generation g plus the logging episode of g - 1) by calling the pieces
of :func:`bfc.coordinator.generation.advance` itself, with ``time.perf_counter`` around each:

- ``batch``:   ``generation.batch_for`` (shuffle, seeds, float32 copies of the populations);
- ``rollout``: the coordinator's local rollout of that batch
  (``bfc.coordinator.service.rollout_threads.roll_out``, 51 episodes = 20,400 rover-steps);
- ``log``:     ``generation.generation_record`` (the critic's F of the logging episode, the row);
- ``critic``:  ``generation.train_critic`` (critic update + scoring of 50 teams);
- ``cem``:     ``generation.evolve`` (``cem.update``: 8 Dirichlet fits + resampling);
- ``other``:   the rest of the step (episode check, selections, statistics, the new state);
- ``total``:   the whole step, the batch to the new state.

After the timed generations, a Run of the same config is driven by the plain
``next_batch``/``apply`` loop and its GenerationRecords (all but ``train_seconds``), CEM state
and critic tables must equal the bench's bit for bit: the bench measures the real thing.

:func:`measure_split` times what a single run does when the other core would idle: the same
step with ``ThreadSplit`` (coordinator/service/compute.py), so the rollout's episodes, the
critics' rovers and the CEM's two kinds run as two pieces on two threads. Wall and process
CPU time per step, and the same bit-for-bit check against the one-thread loop.
"""

from __future__ import annotations

import dataclasses
import statistics
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from bfc.common.constants import N_ROVERS, N_STEPS
from bfc.coordinator import generation
from bfc.coordinator import run_checkpoints as checkpoint
from bfc.coordinator.critics import critic_tables
from bfc.coordinator.generation import initial_state
from bfc.coordinator.run import Run
from bfc.coordinator.run_records import GenerationRecord, RunConfig
from bfc.coordinator.run_state import RunState
from bfc.coordinator.science.pieces import Split
from bfc.coordinator.service.compute import ThreadSplit
from bfc.coordinator.service.rollout_threads import roll_out
from bfc.coordinator.warm_up import warm_up

PHASES = ("batch", "rollout", "log", "critic", "cem", "other", "total")
_clock = time.perf_counter


def roll(batch) -> object:
    """The coordinator's own rollout of a batch (coordinator/service/rollout_threads.py), on
    one thread."""
    return roll_out(batch)


def timed_step(
    config: RunConfig, state: RunState, marks: dict[str, tuple[float, float]] | None = None
) -> tuple[RunState, GenerationRecord | None, dict[str, float], int]:
    """One step of the run of ``config`` at ``state`` (which the step owns, as
    generation.advance does): the batch, the rollout and advance's pieces, timed one by one.

    Returns (the next state, the generation row or None, seconds per phase, rover-steps rolled
    out); fills ``marks`` (if given) with each phase's (start, end) clock readings.
    """
    if generation.has_evaluation(config, state):
        raise AssertionError("the bench must stop before the final evaluation step")
    t_start = _clock()
    batch = generation.batch_for(config, state, f"1:{state.step}")
    t_batch = _clock()
    trajectories = roll(batch)
    t_rollout = _clock()
    started = _clock()  # advance's own clock, for train_seconds
    generation.check_episodes(config, state, trajectories, 1)
    record = None
    t_log0 = t_log = _clock()
    if generation.has_logging(state):
        logging = trajectories.select(slice(-1, None))
        t_log0 = _clock()
        record = generation.generation_record(config, state, logging)
        t_log = _clock()
    t0 = t1 = t2 = t3 = t_log
    populations, pending = state.cem, None
    if generation.has_training(config, state):
        training = trajectories.select(slice(0, config.parameters.cem.teams))
        t0 = _clock()
        move_fitness, target_fitness = generation.train_critic(config, state, training)
        t1 = t2 = _clock()
        populations = generation.evolve(config, state, move_fitness, target_fitness)
        t3 = _clock()
        pending = generation.pending_statistics(config, state, training, move_fitness,
                                                target_fitness, started)
    after = dataclasses.replace(state, step=state.step + 1, cem=populations, pending=pending)
    t_end = _clock()
    seconds = {
        "batch": t_batch - t_start,
        "rollout": t_rollout - t_batch,
        "log": t_log - t_log0,
        "critic": t1 - t0,
        "cem": t3 - t2,
        "total": t_end - t_start,
    }
    seconds["other"] = seconds["total"] - sum(seconds[p] for p in PHASES[:5])
    if marks is not None:
        marks.update(batch=(t_start, t_batch), rollout=(t_batch, t_rollout), log=(t_log0, t_log),
                     critic=(t0, t1), cem=(t2, t3), total=(t_start, t_end))
    return after, record, seconds, trajectories.episodes * N_ROVERS * N_STEPS


def plain_step(run: Run, split: Split | None = None) -> GenerationRecord | None:
    """The coordinator's own loop: next_batch, rollout, apply (split over threads if given)."""
    return run.apply(roll_out(run.next_batch(), split), split)


def measure_split(variant: str, burn_in: int, generations: int) -> dict[str, object]:
    """Median wall and CPU ms per step of one run split over two threads, as a lone run is."""
    warm_up([variant])
    config = RunConfig(variant, seed=1000, sensing=0, generations=burn_in + generations + 2)
    run = Run(1, config)
    walls, cpus, records = [], [], []
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="bench-split") as executor:
        split = ThreadSplit(executor)
        for index in range(burn_in + generations):
            wall, cpu = _clock(), time.process_time()
            records.append(_strip(plain_step(run, split)))
            if index >= burn_in:
                walls.append(_clock() - wall)
                cpus.append(time.process_time() - cpu)
    reference = Run(1, config)
    expected = [_strip(plain_step(reference)) for _ in range(len(records))]
    if expected != records or not _same_state(config, run.state(), reference):
        raise AssertionError(f"{variant}: the split step differs from the one-thread step")
    return {
        "variant": variant,
        "generations_timed": generations,
        "burn_in": burn_in,
        "threads": 2,
        "median_wall_ms": statistics.median(walls) * 1e3,
        "p90_wall_ms": float(np.percentile(np.array(walls) * 1e3, 90)),
        "median_cpu_ms": statistics.median(cpus) * 1e3,
        "identical_to_one_thread": True,
    }


def _strip(record: GenerationRecord | None) -> GenerationRecord | None:
    return None if record is None else dataclasses.replace(record, train_seconds=0.0)


def _same_state(config: RunConfig, state: RunState, run: Run) -> bool:
    """Whether ``state`` is ``run``'s current state, bit for bit (but its timings)."""
    for name in ("move_alpha", "target_alpha", "move_policies", "target_policies"):
        if not np.array_equal(getattr(state.cem, name), getattr(run.cem_state, name)):
            return False
    spec, parameters = run.variant, config.parameters
    sa = critic_tables.named_tables(spec, parameters, state.critic)
    sb = critic_tables.named_tables(spec, parameters, run.critic_tables)
    return sa.keys() == sb.keys() and all(np.array_equal(sa[k], sb[k]) for k in sa)


def measure_variant(
    variant: str, burn_in: int, generations: int, rounds: int, verify: bool = True
) -> dict[str, object]:
    """Median ms per phase over ``generations`` timed steps (after ``burn_in``), ``rounds``
    times with different seeds; round 0 is checked against a plain Run."""
    warm_up([variant])
    per_phase: dict[str, list[float]] = {phase: [] for phase in PHASES}
    rover_steps: list[int] = []
    round_totals: list[float] = []
    verified = None
    checkpoint_ms = checkpoint_bytes = None
    for round_index in range(rounds):
        config = RunConfig(variant, seed=1000 + round_index, sensing=0,
                           generations=burn_in + generations + 2)
        state = initial_state(config)
        records = []
        for _ in range(burn_in):
            state, record, _, _ = timed_step(config, state)
            records.append(_strip(record))
        totals = []
        for _ in range(generations):
            state, record, seconds, steps = timed_step(config, state)
            records.append(_strip(record))
            for phase in PHASES:
                per_phase[phase].append(seconds[phase])
            totals.append(seconds["total"])
            rover_steps.append(steps)
        round_totals.append(statistics.median(totals) * 1e3)
        if round_index == 0:
            if verify:
                reference = Run(1, config)
                expected = [_strip(plain_step(reference)) for _ in range(len(records))]
                verified = expected == records and _same_state(config, state, reference)
                if not verified:
                    raise AssertionError(f"{variant}: bench step differs from Run.apply")
            checkpoint_ms, checkpoint_bytes = _checkpoint_cost(Run(1, config, state))
    medians = {phase: statistics.median(values) * 1e3 for phase, values in per_phase.items()}
    steps = statistics.median(rover_steps)
    rollout_s = statistics.median(per_phase["rollout"])
    return {
        "variant": variant,
        "generations_timed": generations * rounds,
        "burn_in": burn_in,
        "rounds": rounds,
        "median_ms": medians,
        "p90_total_ms": float(np.percentile(np.array(per_phase["total"]) * 1e3, 90)),
        "round_median_total_ms": round_totals,
        "compute_ms": medians["rollout"] + medians["critic"] + medians["cem"],
        "rover_steps_per_batch": steps,
        "rover_steps_per_s": steps / rollout_s,
        "identical_to_run_apply": verified,
        "checkpoint_dump_ms": checkpoint_ms,
        "checkpoint_bytes": checkpoint_bytes,
    }


def _checkpoint_cost(run: Run) -> tuple[float, int]:
    """What a checkpoint of this run costs the service loop (run_checkpoints.dump)."""
    samples = []
    blob = b""
    for _ in range(3):
        started = _clock()
        blob = checkpoint.dump(run)
        samples.append((_clock() - started) * 1e3)
    return statistics.median(samples), len(blob)


def measure_all(
    variants: list[str], burn_in: int, generations: int, rounds: int, progress=None
) -> dict[str, dict[str, object]]:
    results = {}
    for variant in variants:
        if progress is not None:
            progress(f"in-process: {variant}")
        results[variant] = measure_variant(variant, burn_in, generations, rounds)
    return results


def rollout_summary(results: dict[str, dict[str, object]]) -> dict[str, float]:
    """Rover-steps per second over every variant's batches (median of per-variant medians)."""
    rates = [float(r["rover_steps_per_s"]) for r in results.values()]
    return {
        "rover_steps_per_s_median": statistics.median(rates),
        "rover_steps_per_s_min": min(rates),
        "rover_steps_per_s_max": max(rates),
        "rover_steps_per_batch": float(
            statistics.median(float(r["rover_steps_per_batch"]) for r in results.values())
        ),
    }
