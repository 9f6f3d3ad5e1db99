"""Anytime-valid confidence sequences and the decision states of studies that decide their
seeds (docs/method.md §9): the one module that the ``[decide]`` scheduler, the database's
decisions, ``status``, ``table``, ``compare`` and the page call.

A comparison is an arm against a baseline arm, paired by seed; its data are the differences
d_1..d_n (arm minus baseline) of the runs' converged scores (§5.2). Assumed i.i.d. normal with
unknown mean Delta and unknown variance, they get the t confidence sequence of Lai (1976),
the inversion of the scale-invariant mixture martingale (Wang and Ramdas 2024; Pérez-Ortiz,
Lardy, de Heide and Grünwald 2024). With y_i = d_i - m, c = 1 + n g, g = effect_size ** 2,
rho = n mean(y) ** 2 / sum(y ** 2):

    E_n(m) = c ** -1/2 * (1 - (1 - 1/c) rho) ** -n/2
           = c ** -1/2 * [(1 + t^2/nu) / (1 + t^2/(nu c))] ** n/2       (nu = n - 1)

is the Bayes factor of a N(0, g) prior on (Delta - m) / sigma against Delta = m, with the
right Haar prior 1/sigma on sigma in both. Under Delta = m it is a nonnegative martingale
starting at E_1 = 1, so by Ville's inequality P(some n has E_n(Delta) >= 1/alpha) <= alpha.
The sequence {m : E_n(m) < 1/alpha} is mean +- s sqrt(nu r / n), K = (sqrt(c)/alpha) ** 2/n,
r = (K - 1) / (1 - K/c) when K < c, the whole line otherwise (:func:`radius_multiplier`).

A decision (:func:`decide`) is "within" the smallest effect when the interval lies in
[-min_effect, min_effect], else "above" (lower > 0), "below" (upper < 0) or "undecided". A
wrong decision implies that the sequence missed the true Delta at that round, and the sequence
misses at some round with probability at most alpha, whatever the rule that chose when to look
or to stop: so the chance of any wrong decision over the whole study is at most alpha *per
comparison* (no correction is made over the several comparisons of a study).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

UNDECIDED = "undecided"
ABOVE = "above"
BELOW = "below"
WITHIN = "within"
STATES = (UNDECIDED, ABOVE, BELOW, WITHIN)

ASSUMPTIONS = (
    "The decisions assume that a comparison's paired differences (arm minus baseline "
    "converged score, one per seed) are independent across seeds and close to normal, with "
    "an unknown mean and variance: the anytime-valid t confidence sequence (docs/method.md "
    "§9). Independence holds by construction, each seed being its own run; near-normality is "
    "an assumption, and strongly skewed or heavy-tailed differences can make its error rate "
    "differ from alpha. Bounded-range sequences assume nothing but the range, but the score's "
    "range is loose ([0, pois x steps], 0 to 400 by default, for scores near 5) and they "
    "would need hundreds of seeds to decide what this one decides with a few.")


@dataclass(frozen=True)
class DecideRule:
    """A comparison's question: the error level ``alpha``, the smallest difference that matters
    ``min_effect`` (in score units), and ``effect_size``, the prior SD of the standardised
    effect (Delta - m) / sigma of the mixture (1: the unit-information choice, docs/method.md
    §9), which sets where the sequence is tightest, not its validity."""

    alpha: float = 0.05
    min_effect: float = 0.0
    effect_size: float = 1.0

    def __post_init__(self) -> None:
        self.check()

    def check(self) -> None:
        """ValueError naming the fix, for a rule no sequence can follow."""
        if not (isinstance(self.alpha, (int, float)) and 0 < self.alpha < 1):
            raise ValueError(f"alpha must be a number between 0 and 1 (exclusive), "
                             f"got {self.alpha!r}; the default is 0.05")
        if not (isinstance(self.min_effect, (int, float)) and 0 <= self.min_effect < math.inf):
            raise ValueError(f"min_effect must be a finite number >= 0 (in score units), "
                             f"got {self.min_effect!r}; the default is 0")
        if not (isinstance(self.effect_size, (int, float))
                and 0 < self.effect_size < math.inf):
            raise ValueError(f"effect_size must be a finite number > 0, "
                             f"got {self.effect_size!r}; the default is 1")


@dataclass(frozen=True)
class SequencePoint:
    """The sequence after ``pairs`` differences: their mean (None for none), the interval
    (-inf/inf where unbounded) and the decision state (one of :data:`STATES`)."""

    pairs: int
    mean: float | None
    lower: float
    upper: float
    state: str

    def as_json(self) -> dict:
        """A JSON-ready dict; the infinite ends of an unbounded interval are None."""
        return {"pairs": self.pairs, "mean": self.mean,
                "lower": self.lower if math.isfinite(self.lower) else None,
                "upper": self.upper if math.isfinite(self.upper) else None,
                "state": self.state}


def _finite_array(differences: Sequence[float]) -> np.ndarray:
    values = np.asarray(differences, dtype=float).reshape(-1)
    if not np.all(np.isfinite(values)):
        raise ValueError("differences must be finite numbers: leave out the pairs whose run "
                         "has no converged score")
    return values


def radius_multiplier(pairs: int, rule: DecideRule) -> float:
    """sqrt(nu r / n): the interval's half-width over the differences' sample SD after
    ``pairs`` differences; inf when the interval is the whole line (n < 2, or K >= c)."""
    if pairs < 2:
        return math.inf
    c = 1.0 + pairs * rule.effect_size ** 2
    log_k = (math.log(c) - 2.0 * math.log(rule.alpha)) / pairs  # K = (sqrt(c)/alpha)^(2/n)
    k = math.exp(log_k)
    if k >= c:
        return math.inf
    r = math.expm1(log_k) / (1.0 - k / c)
    return math.sqrt((pairs - 1) * r / pairs)


def bounds_and_states(means, standard_deviations, multipliers, min_effect: float):
    """The interval ends and states of many (mean, SD, multiplier) at once, as arrays: the one
    decision rule, used by :func:`decide` and by the simulation check (which also passes wrong
    multipliers, to show that it catches them). An infinite multiplier is the whole line, zero
    SD with a finite one the point [mean, mean]."""
    means, deviations, multipliers = np.broadcast_arrays(
        np.asarray(means, dtype=float), np.asarray(standard_deviations, dtype=float),
        np.asarray(multipliers, dtype=float))
    bounded = np.isfinite(multipliers)
    radius = np.where(bounded, deviations * np.where(bounded, multipliers, 0.0), np.inf)
    lower, upper = means - radius, means + radius
    states = np.full(means.shape, UNDECIDED, dtype=object)
    states[upper < 0] = BELOW
    states[lower > 0] = ABOVE
    states[bounded & (lower >= -min_effect) & (upper <= min_effect)] = WITHIN
    return lower, upper, states


def interval(differences: Sequence[float], rule: DecideRule) -> tuple[float, float]:
    """The confidence sequence's interval for Delta after these differences."""
    point = decide(differences, rule)
    return point.lower, point.upper


def log_e_value(differences: Sequence[float], hypothesised_mean: float,
                effect_size: float) -> float:
    """ln E_n(m), the evidence against Delta = m (module docstring); 0 (E = 1) for fewer than
    2 differences, and for differences all equal to m, where rho is 0/0."""
    if not 0 < effect_size < math.inf:
        raise ValueError(f"effect_size must be a finite number > 0, got {effect_size!r}")
    values = _finite_array(differences) - hypothesised_mean
    n = values.size
    if n < 2:
        return 0.0
    mean = float(values.mean())
    total = float(np.sum((values - mean) ** 2)) + n * mean * mean  # sum of y^2, centred first
    if total == 0.0:
        return 0.0
    rho = min(1.0, n * mean * mean / total)
    c = 1.0 + n * effect_size ** 2
    return -0.5 * math.log(c) - 0.5 * n * math.log1p(-(1.0 - 1.0 / c) * rho)


def decide(differences: Sequence[float], rule: DecideRule) -> SequencePoint:
    """The point of the sequence after all these differences, and its decision state."""
    values = _finite_array(differences)
    n = values.size
    if n == 0:
        return SequencePoint(0, None, -math.inf, math.inf, UNDECIDED)
    mean = float(values.mean())
    deviation = float(values.std(ddof=1)) if n >= 2 else 0.0
    lower, upper, states = bounds_and_states(mean, deviation, radius_multiplier(n, rule),
                                             rule.min_effect)
    return SequencePoint(n, mean, float(lower), float(upper), str(states.item()))


def _checked_rounds(rounds: Sequence[int]) -> list[int]:
    rounds = [int(value) for value in rounds]
    if not rounds or rounds[0] < 1 or any(b <= a for a, b in zip(rounds, rounds[1:], strict=False)):
        raise ValueError(f"rounds must be increasing seed counts >= 1, got {rounds}")
    return rounds


def sequence(differences: Sequence[float], rule: DecideRule,
             rounds: Sequence[int] | None = None) -> list[SequencePoint]:
    """The point at each prefix length of ``rounds`` (default every n from 2 to the number of
    differences); rounds past the differences at hand are left out."""
    values = _finite_array(differences)
    rounds = list(range(2, values.size + 1)) if rounds is None else _checked_rounds(rounds)
    return [decide(values[:n], rule) for n in rounds if n <= values.size]


def seed_rounds(start_seeds: int, add_seeds: int, max_seeds: int) -> list[int]:
    """The seed counts at which a study looks: (3, 2, 10) -> [3, 5, 7, 9, 10]."""
    if start_seeds < 2:
        raise ValueError(f"start_seeds must be at least 2 (a sequence needs 2 pairs), "
                         f"got {start_seeds}")
    if add_seeds < 1:
        raise ValueError(f"add_seeds must be at least 1, got {add_seeds}")
    if max_seeds < start_seeds:
        raise ValueError(f"max_seeds ({max_seeds}) must be at least start_seeds "
                         f"({start_seeds})")
    rounds = list(range(start_seeds, max_seeds + 1, add_seeds))
    return rounds if rounds[-1] == max_seeds else rounds + [max_seeds]


def first_decision(differences: Sequence[float], rule: DecideRule,
                   rounds: Sequence[int]) -> SequencePoint:
    """The study's stopping rule: the point of the first round whose state is decided, or the
    point of the last round at hand (undecided). Before the first round is reached, the point
    of the differences at hand, marked undecided: the schedule has not looked yet."""
    points = sequence(differences, rule, rounds)
    for point in points:
        if point.state != UNDECIDED:
            return point
    if points:
        return points[-1]
    return replace(decide(differences, rule), state=UNDECIDED)


def state_text(state: str, arm: str, baseline: str) -> str:
    """The words of a state: "A > B", "A < B", "within the smallest effect", "undecided"."""
    texts = {ABOVE: f"{arm} > {baseline}", BELOW: f"{arm} < {baseline}",
             WITHIN: "within the smallest effect", UNDECIDED: UNDECIDED}
    if state not in texts:
        raise ValueError(f"unknown decision state {state!r}; expected one of {STATES}")
    return texts[state]
