"""What a joined coordinator's report may say of a run it leased (docs/design.md §7.3).

common/run_protocol.py checks a report's shape and types. This module checks its values
against the lease it claims, as strictly as dispatch.py checks a worker's trajectories, so
that nothing a member sends can store an impossible row, skip or repeat a generation, finish
a run early, or undo work that is not its own:

- rows are contiguous from the generation the lease expects next, never past the run's
  length, and every value is finite and in the metric's range (a score is a team's capture
  count over an episode: an integer in [0, steps x POIs]);
- ``generations_done`` follows the rows;
- a rewind goes back only inside the member's own span (from the lease's start on);
- ``completed`` only with every generation done, and with the evaluation the run's config
  asks for; the evaluation is finite and in range;
- a checkpoint's step is one the report's rows passed (or the first one of them).

:func:`check_run_rows` raises :class:`RunRowsRefused` with a one-line reason, which
quarantines the member (run_lending.py). It is pure: no Zenoh, no store.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from bfc.common import run_protocol as rp
from bfc.coordinator.run_records import RunConfig

_SCORE_FIELDS = ("score", "mean_return", "best_return")
_INTEGER_SCORES = ("score", "best_return")


class RunRowsRefused(ValueError):
    """A report breaks a rule of its lease; the message says which, in one line."""


@dataclass
class LeaseView:
    """What a report is checked against: the run's config and where the lease stands."""

    config: RunConfig
    start_generation: int  #: generations done when the lease was given
    next_generation: int  #: the generation of the next row the lease expects


def score_bound(config: RunConfig) -> float:
    """The largest team score an episode can have: every POI captured at every step."""
    domain = config.parameters.domain
    return float(domain.steps * domain.pois)


def check_row(row: list, config: RunConfig, expected_generation: int) -> None:
    generation = row[0]
    if generation != expected_generation:
        raise RunRowsRefused(f"row of generation {generation}, expected {expected_generation}")
    if generation >= config.generations:
        raise RunRowsRefused(f"row of generation {generation}, past the run's "
                            f"{config.generations}")
    bound = score_bound(config)
    for name, value in zip(rp.ROW_FIELDS[1:], row[1:], strict=True):
        if value is None:
            continue  # rp.decode_run_rows allows None only where a variant has no value
        if not math.isfinite(value):
            raise RunRowsRefused(f"generation {generation}: {name} is {value}")
        if name in _SCORE_FIELDS and not 0.0 <= value <= bound:
            raise RunRowsRefused(f"generation {generation}: {name} {value} outside [0, {bound}]")
        if name in _INTEGER_SCORES and not float(value).is_integer():
            raise RunRowsRefused(f"generation {generation}: {name} {value} is not a whole score")
        if name == "trace_lambda" and not 0.0 <= value <= 1.0:
            raise RunRowsRefused(f"generation {generation}: trace_lambda {value} outside [0, 1]")
        if name in ("critic_error", "train_seconds") and value < 0.0:
            raise RunRowsRefused(f"generation {generation}: {name} {value} is negative")


def check_evaluation(evaluation: list, config: RunConfig) -> None:
    episodes, mean, sd = evaluation
    if episodes != config.evaluation_episodes:
        raise RunRowsRefused(f"evaluation of {episodes} episodes, the run asks for "
                            f"{config.evaluation_episodes}")
    bound = score_bound(config)
    if not (math.isfinite(mean) and 0.0 <= mean <= bound):
        raise RunRowsRefused(f"evaluation mean {mean} outside [0, {bound}]")
    if not (math.isfinite(sd) and 0.0 <= sd <= bound):
        raise RunRowsRefused(f"evaluation sd {sd} outside [0, {bound}]")


def check_run_rows(report: rp.RunRows, lease: LeaseView) -> int:
    """Check ``report`` against ``lease``; returns the generation of the next row the lease
    then expects. Raises RunRowsRefused."""
    config = lease.config
    expected = lease.next_generation
    if report.rewind is not None:
        if not lease.start_generation <= report.rewind <= expected:
            raise RunRowsRefused(f"rewind to generation {report.rewind}, outside its own span "
                                f"[{lease.start_generation}, {expected}]")
        expected = report.rewind
    first = expected
    for row in report.rows:
        check_row(row, config, expected)
        expected += 1
    if report.generations_done != expected and (report.rows or report.rewind is not None):
        raise RunRowsRefused(f"generations_done {report.generations_done} after rows up to "
                            f"{expected}")
    if report.checkpoint is not None:
        step = report.checkpoint[0]
        # A run at step s has rows through s - 2 (the logging episode of s - 1 is in step s);
        # it was taken between two of the report's rows, or after them.
        if not first <= max(0, step - 1) <= expected or step > config.generations + 1:
            raise RunRowsRefused(f"checkpoint at step {step}, not within the report's rows "
                                f"[{first}, {expected}]")
    for team in report.logging_teams:
        if not lease.start_generation <= team[0] < expected:
            raise RunRowsRefused(f"logging team of generation {team[0]}, outside its span")
    if report.evaluation is not None:
        if expected < config.generations:
            raise RunRowsRefused(f"an evaluation at generation {expected} of "
                                f"{config.generations}")
        check_evaluation(report.evaluation, config)
    if report.final_state is not None and (
            expected != config.generations or report.final_state[0] != config.generations + 1):
        raise RunRowsRefused(f"a final state at generation {expected} of {config.generations}")
    if report.status == "completed" and expected != config.generations:
        raise RunRowsRefused(f"completed after {expected} of {config.generations} generations")
    return expected
