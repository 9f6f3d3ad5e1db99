"""The decision rule of coordinator/results/sequences.py holds its error level (docs/method.md
§9, issue 23 "What must be shown"): simulated studies of paired differences, following a
study's schedule with its stopping rule, decide wrongly in at most alpha of them, within
simulation error; with a real difference they decide, and the seeds that takes are reported.
The same check flags a wrong radius (the fixed-n t interval looked at every round), so it can
fail. Non-normal differences are reported, asserting only what holds.

The simulation (:func:`simulate`) is vectorised over studies but decides with the module's
own :func:`bounds_and_states` and :func:`radius_multiplier`, and a sample of its studies is
checked against :func:`first_decision` itself. ``python bench/decide_simulation.py`` prints
the same figures as a table (it imports this module: tests do not import bench).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest
from scipy import stats

from bfc.coordinator.results.sequences import (
    ABOVE,
    BELOW,
    UNDECIDED,
    WITHIN,
    DecideRule,
    bounds_and_states,
    first_decision,
    radius_multiplier,
    seed_rounds,
)

STUDIES = 4000
SCHEDULE = seed_rounds(3, 2, 10)
LONG_HORIZON = list(range(2, 201))


def normal(rng: np.random.Generator, shape) -> np.ndarray:
    return rng.standard_normal(shape)


def student_t3(rng: np.random.Generator, shape) -> np.ndarray:
    """t with 3 degrees of freedom, scaled to SD 1: symmetric, heavy-tailed."""
    return rng.standard_t(3, shape) / math.sqrt(3.0)


def lognormal(spread: float) -> Callable:
    """exp(N(0, spread^2)), centred and scaled to mean 0 and SD 1: right-skewed, skewness
    (e^(s^2) + 2) sqrt(e^(s^2) - 1): 1.75 for s = 0.5, 6.18 for s = 1."""
    mean = math.exp(0.5 * spread ** 2)
    deviation = math.sqrt(math.exp(spread ** 2) - 1.0) * mean

    def draw(rng: np.random.Generator, shape) -> np.ndarray:
        return (rng.lognormal(0.0, spread, shape) - mean) / deviation
    return draw


def two_modes(rng: np.random.Generator, shape) -> np.ndarray:
    """N(0, 1), 3 lower in a fifth of the draws (a run that fails to converge), centred and
    scaled to mean 0 and SD 1: left-skewed, two modes."""
    draws = rng.standard_normal(shape) - 3.0 * (rng.random(shape) < 0.2)
    return (draws + 0.6) / math.sqrt(1.0 + 9.0 * 0.2 * 0.8)


#: the shapes of the differences' noise, each of mean 0 and SD 1
NOISES: dict[str, Callable] = {
    "normal": normal, "t, 3 df": student_t3, "two modes": two_modes,
    "lognormal, skew 1.75": lognormal(0.5), "lognormal, skew 6.18": lognormal(1.0)}


def t_interval_multiplier(pairs: int, rule: DecideRule) -> float:
    """A deliberately wrong radius: the fixed-n 1 - alpha t interval, t(1 - alpha/2, n - 1) /
    sqrt(n), valid at one n chosen in advance but not when looked at every round."""
    if pairs < 2:
        return math.inf
    return float(stats.t.ppf(1 - rule.alpha / 2, pairs - 1)) / math.sqrt(pairs)


@dataclass(frozen=True)
class Outcome:
    """Simulated studies: the state each stopped with and the seeds it had then."""

    states: np.ndarray
    pairs: np.ndarray
    data: np.ndarray
    difference: float
    min_effect: float

    @property
    def wrong(self) -> np.ndarray:
        """A decision that the true difference contradicts."""
        wrong_within = (self.states == WITHIN) & (abs(self.difference) > self.min_effect)
        return (((self.states == ABOVE) & (self.difference <= 0))
                | ((self.states == BELOW) & (self.difference >= 0)) | wrong_within)

    @property
    def decided(self) -> np.ndarray:
        return self.states != UNDECIDED

    def wrong_rate(self) -> tuple[float, float]:
        """The fraction of studies decided wrongly, and its simulation standard error."""
        rate = float(self.wrong.mean())
        return rate, math.sqrt(max(rate * (1 - rate), 1e-12) / self.states.size)


def simulate(difference: float, rounds: list[int], rule: DecideRule | None = None,
             noise: Callable = normal, studies: int = STUDIES, seed: int = 0,
             multiplier: Callable[[int, DecideRule], float] = radius_multiplier) -> Outcome:
    """``studies`` studies of paired differences ``difference + noise`` (noise of SD 1, so
    ``difference`` is Delta / sigma), each looking at the given rounds and stopping at the
    first decided one (:func:`first_decision`'s rule); the default rule unless given."""
    rule = rule or DecideRule()
    rng = np.random.default_rng(seed)
    data = difference + noise(rng, (studies, rounds[-1]))
    states = np.full(studies, UNDECIDED, dtype=object)
    pairs = np.full(studies, rounds[-1])
    open_ = np.ones(studies, dtype=bool)
    sums, squares = np.cumsum(data, axis=1), np.cumsum(data * data, axis=1)
    for n in rounds:
        means = sums[:, n - 1] / n
        variance = np.maximum(squares[:, n - 1] - n * means * means, 0.0) / (n - 1)
        _, _, now = bounds_and_states(means, np.sqrt(variance), multiplier(n, rule),
                                      rule.min_effect)
        stopping = open_ & (now != UNDECIDED)
        states[stopping], pairs[stopping] = now[stopping], n
        open_ &= ~stopping
    return Outcome(states, pairs, data, difference, rule.min_effect)


def within_limit(outcome: Outcome, alpha: float) -> bool:
    rate, error = outcome.wrong_rate()
    return rate <= alpha + 3 * error


def test_simulation_is_the_modules_stopping_rule() -> None:
    # The vectorised simulation decides as first_decision does, study by study.
    for difference in (0.0, 1.0):
        outcome = simulate(difference, SCHEDULE, studies=300, seed=7)
        for row, state, pairs in zip(outcome.data, outcome.states, outcome.pairs, strict=True):
            point = first_decision(row, DecideRule(), SCHEDULE)
            assert (point.state, point.pairs) == (state, pairs)


@pytest.mark.parametrize("rounds", [SCHEDULE, LONG_HORIZON], ids=["3-2-10", "every-n-to-200"])
@pytest.mark.parametrize("rule", [DecideRule(), DecideRule(alpha=0.1),
                                  DecideRule(min_effect=0.5)], ids=["0.05", "0.1", "min-0.5"])
def test_no_difference_decides_wrongly_at_most_alpha(rounds, rule) -> None:
    outcome = simulate(0.0, rounds, rule, seed=1)
    rate, error = outcome.wrong_rate()
    print(f"no difference, {len(rounds)} rounds, {rule}: wrong {rate:.4f} +- {error:.4f}")
    assert within_limit(outcome, rule.alpha), (rate, error)


@pytest.mark.parametrize("difference", [-1.0, 0.5])
def test_a_difference_within_min_effect_is_not_decided_wrongly(difference) -> None:
    # |Delta| <= min_effect: "within" is right, and "above" is right for Delta = 0.5 > 0; with
    # |Delta| > min_effect "within" is wrong.
    outcome = simulate(difference, LONG_HORIZON, DecideRule(min_effect=0.75), seed=2)
    assert within_limit(outcome, 0.05), outcome.wrong_rate()


def test_a_known_difference_decides() -> None:
    clear = simulate(2.0, SCHEDULE, seed=3)
    print(f"Delta/sigma 2, 3-2-10: decided {clear.decided.mean():.3f}, "
          f"mean seeds {clear.pairs.mean():.2f}, wrong {clear.wrong.mean():.4f}")
    assert clear.decided.mean() > 0.9 and clear.wrong.sum() == 0
    assert (clear.states == ABOVE).mean() == clear.decided.mean()
    assert np.median(clear.pairs) <= 7
    moderate = simulate(-1.0, LONG_HORIZON, seed=4)
    print(f"Delta/sigma -1, every n to 200: decided {moderate.decided.mean():.3f}, "
          f"mean seeds {moderate.pairs.mean():.1f}, median {np.median(moderate.pairs)}")
    assert (moderate.states == BELOW).mean() > 0.99
    assert np.median(moderate.pairs) <= 20
    within_ten = simulate(1.0, SCHEDULE, seed=5)
    print(f"Delta/sigma 1, 3-2-10: decided {within_ten.decided.mean():.3f}")
    assert within_ten.decided.mean() > 0.25  # one sigma is not always clear in 10 seeds


def test_the_check_flags_a_wrong_radius() -> None:
    # The fixed-n t interval is right at one n, not at every round: the same check fails it.
    wrong = simulate(0.0, LONG_HORIZON, multiplier=t_interval_multiplier, seed=1)
    rate, error = wrong.wrong_rate()
    print(f"fixed-n t interval at every n to 200: wrong {rate:.4f} +- {error:.4f}")
    assert not within_limit(wrong, 0.05) and rate > 0.25
    scheduled = simulate(0.0, SCHEDULE, multiplier=t_interval_multiplier, seed=1)
    assert not within_limit(scheduled, 0.05)  # even five looks inflate it


#: what holds for each non-normal noise with no difference (seed 6), per schedule: the error
#: level kept (within simulation error), near it (below 2 alpha), or broken (above it)
NON_NORMAL = [("t, 3 df", SCHEDULE, "kept"), ("t, 3 df", LONG_HORIZON, "kept"),
              ("two modes", SCHEDULE, "kept"), ("two modes", LONG_HORIZON, "near"),
              ("lognormal, skew 1.75", SCHEDULE, "kept"),
              ("lognormal, skew 6.18", SCHEDULE, "broken"),
              ("lognormal, skew 6.18", LONG_HORIZON, "broken")]


@pytest.mark.parametrize("name, rounds, expected", NON_NORMAL,
                         ids=[f"{name}-{len(rounds)}" for name, rounds, _ in NON_NORMAL])
def test_non_normal_differences(name, rounds, expected) -> None:
    # Where the assumption matters. Symmetric heavy tails leave the rule conservative; a
    # failure mode of a fifth of the runs and moderate skew keep the level at the study's
    # schedule, but reach or exceed it over 200 looks (bench/decide_simulation.py); strong
    # skew breaks it, with one-sided errors ("below" for a right skew: a sample with a low
    # mean has a low SD too, so its t is far below 0).
    outcome = simulate(0.0, rounds, noise=NOISES[name], seed=6)
    rate, error = outcome.wrong_rate()
    print(f"{name}, no difference, {len(rounds)} rounds: wrong {rate:.4f} +- {error:.4f}")
    if expected == "kept":
        assert within_limit(outcome, 0.05), (rate, error)
    elif expected == "near":
        assert rate < 2 * 0.05, (rate, error)
    else:
        assert rate > 0.05 + 3 * error and (outcome.states == ABOVE).sum() == 0
