"""Stand-in runs for the scale simulation (bench/scale_simulation.py): generations that cost a
calibrated amount of wall time without computing, with real-sized states.

:func:`install` replaces, in the process that calls it, the two steps of a run that compute:

- the rollout (``rollout_threads._roll_out_range``, which the local rollout threads, the
  chained applies and span_checks.py's verification all go through) returns zero
  trajectories of the batch's real shapes;
- the step (``generation.advance``, which ``Run.apply`` calls) sleeps for the variant's
  calibrated CPU seconds per generation, then makes the step's records from a hash of
  (seed, generation): a score that is a whole number of captures, fitnesses and returns, the
  critic's score for variants with a critic, the variant's real trace factor, and the final
  evaluation at the last step. The state keeps its real CEM populations and critic tables
  (16 MB for a combined-ensemble run), so checkpoints, leases and final states are real-sized
  and pass the real checks (store/checkpoint_checks.py, run_rows_checks.py).

Everything is a pure function of (config, state), so a first coordinator with the same stand-in
installed computes a member's span again to the same rows and state digest
(coordinator/service/span_checks.py): verification runs, at the stand-in's cost (the real cost
is bench/member_checks.py's). Nothing of the product is changed on disk; this module only
patches module attributes of the process it runs in.

:func:`calibrate` measures what the stand-in sleeps: the CPU time (``time.thread_time``) of a
real generation, ``run.apply(roll_out(run.next_batch()))`` on one thread, per variant.
"""

from __future__ import annotations

import contextlib
import hashlib
import statistics
import threading
import time
from dataclasses import replace

import numpy as np

from bfc.common.trajectories import Trajectories
from bfc.coordinator import generation
from bfc.coordinator.critics import variant as variant_spec
from bfc.coordinator.run_records import EvaluationRecord, GenerationRecord
from bfc.coordinator.run_state import PendingStatistics
from bfc.coordinator.service import rollout_threads

#: the step stand-in's sleep per generation, seconds, by variant (set by install)
_SECONDS: dict[str, float] = {}
#: on a first coordinator: what the spans it verifies sleep (by variant), and its own runs
_VERIFY_SECONDS: dict[str, float] = {}
_OWNER_SECONDS: list[float | None] = [None]
#: the thread span_checks.py's SpanVerifier checks spans on
VERIFIER_THREAD = "bfc-span-checks"


def sleep_seconds(variant: str) -> float:
    """What one stand-in step of ``variant`` sleeps on the calling thread."""
    if _VERIFY_SECONDS and threading.current_thread().name == VERIFIER_THREAD:
        return _VERIFY_SECONDS.get(variant, 0.0)
    if _OWNER_SECONDS[0] is not None:
        return _OWNER_SECONDS[0]
    return _SECONDS.get(variant, 0.0)


def _unit(seed: int, step: int, what: str) -> float:
    """A number in [0, 1) from (seed, step, what): deterministic in every process."""
    digest = hashlib.blake2b(f"{seed}:{step}:{what}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "little") / 2**64


def stand_in_roll_out(batch, first: int, stop: int) -> Trajectories:
    """Zero trajectories of the batch's episodes ``first``..``stop``, of their real shapes."""
    episodes, rovers, steps = stop - first, batch.domain.rovers, batch.domain.steps
    return Trajectories(
        obs=np.zeros((episodes, rovers, steps), np.uint8),
        moves=np.zeros((episodes, rovers, steps), np.uint8),
        targets=np.zeros((episodes, rovers, steps), np.uint8),
        rewards=np.zeros((episodes, steps), np.uint8),
    )


def stand_in_advance(config, state, trajectories, split=None, run_id: int = 0):
    """``generation.advance`` without computing: the same records' kinds and the same state
    shapes, made from a hash of (seed, step), after sleeping the variant's CPU time."""
    generation.check_episodes(config, state, trajectories, run_id)
    seconds = sleep_seconds(config.variant)
    time.sleep(seconds)
    spec = variant_spec(config.variant)
    domain = config.parameters.domain
    seed, step = config.seed, state.step
    evaluation = None
    if generation.has_evaluation(config, state):
        evaluation = EvaluationRecord(
            episodes=config.evaluation_episodes,
            mean_return=round(_unit(seed, step, "eval") * domain.steps, 3),
            sd_return=round(_unit(seed, step, "eval-sd") * 3.0, 3))
    record = None
    if generation.has_logging(state):
        pending = state.pending
        score = float(int(_unit(seed, step, "score") * domain.steps * domain.pois))
        critic_f = critic_error = None
        if spec.has_critic:
            critic_f = score + _unit(seed, step, "critic") - 0.5
            critic_error = (critic_f - score) ** 2
        record = GenerationRecord(
            generation=step - 1, score=score,
            trace_lambda=None if np.isnan(pending.trace_lambda) else pending.trace_lambda,
            mean_fitness=pending.mean_fitness, best_fitness=pending.best_fitness,
            mean_return=pending.mean_return, best_return=pending.best_return,
            critic_f=critic_f, critic_error=critic_error,
            train_seconds=pending.train_seconds)
    pending = None
    if generation.has_training(config, state):
        mean = _unit(seed, step, "mean") * 10.0
        pending = PendingStatistics(
            trace_lambda=spec.lambda_for(step, config.parameters),
            mean_fitness=mean, best_fitness=mean + _unit(seed, step, "best"),
            mean_return=mean, best_return=float(int(mean) + 1),
            train_seconds=seconds)
    after = replace(state, step=step + 1, pending=pending,
                    evaluation=evaluation or state.evaluation)
    return generation.Advanced(after, record, evaluation)


def install(seconds_by_variant: dict[str, float],
            verify_seconds: dict[str, float] | None = None,
            owner_seconds: float | None = None) -> None:
    """Patch this process's rollout and step with the stand-ins (see the module). A first
    coordinator gives ``owner_seconds`` (what a step of its own runs sleeps) and
    ``verify_seconds`` (what a step of a span it verifies sleeps, by variant)."""
    _set_sleeps(seconds_by_variant, verify_seconds, owner_seconds)
    rollout_threads._roll_out_range = stand_in_roll_out
    generation.advance = stand_in_advance


def _set_sleeps(seconds_by_variant: dict[str, float], verify_seconds: dict[str, float] | None,
                owner_seconds: float | None) -> None:
    _SECONDS.clear()
    _SECONDS.update(seconds_by_variant)
    _VERIFY_SECONDS.clear()
    _VERIFY_SECONDS.update(verify_seconds or {})
    _OWNER_SECONDS[0] = owner_seconds


@contextlib.contextmanager
def installed(seconds_by_variant: dict[str, float], **keywords):
    """:func:`install` for the duration of a ``with`` block, then the real steps again."""
    real_rollout, real_advance = rollout_threads._roll_out_range, generation.advance
    install(seconds_by_variant, **keywords)
    try:
        yield
    finally:
        rollout_threads._roll_out_range, generation.advance = real_rollout, real_advance
        _set_sleeps({}, None, None)


def calibrate(variants: list[str], generations: int = 30, warm: int = 10) -> dict[str, dict]:
    """Per variant: the median and mean thread CPU ms of one real generation (rollout, apply
    and next batch on one thread), over ``generations`` after ``warm`` untimed ones."""
    from bfc.coordinator.run import Run
    from bfc.coordinator.run_records import RunConfig
    from bfc.coordinator.warm_up import warm_up

    warm_up(variants)
    figures = {}
    for name in variants:
        run = Run(1, RunConfig(name, 0, 0, 6000, 100))
        samples = []
        batch = run.next_batch()
        for index in range(warm + generations):
            started = time.thread_time()
            run.apply(rollout_threads.roll_out(batch))
            batch = run.next_batch()
            if index >= warm:
                samples.append(time.thread_time() - started)
        figures[name] = {"median_ms": round(statistics.median(samples) * 1e3, 3),
                         "mean_ms": round(statistics.fmean(samples) * 1e3, 3)}
    return figures
