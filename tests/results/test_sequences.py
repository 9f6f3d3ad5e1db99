"""coordinator/results/sequences.py from the maths: the closed-form E_n against a numerical
integral of its definition, the interval's ends against a root finder, E[E_n] = 1 under the
null, hand-computed examples, the edge cases and the small helpers (docs/method.md §9)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate, optimize, stats

from bfc.coordinator.results.sequences import (
    ABOVE,
    BELOW,
    STATES,
    UNDECIDED,
    WITHIN,
    DecideRule,
    SequencePoint,
    decide,
    first_decision,
    interval,
    log_e_value,
    radius_multiplier,
    seed_rounds,
    sequence,
    state_text,
)

DATA_SETS = [
    [0.3, -1.1],
    [1.2, 0.4, 2.1],
    [0.5, 1.7, -0.2, 0.9, 1.4],
    [4.5, 5.2, 4.9, 5.3, 5.1, 5.1],
]


def integrated_e_value(values, mean: float, effect_size: float) -> float:
    """E_n(m) from its definition: the likelihood of y = d - m with mean delta * sigma,
    integrated over delta ~ N(0, g) and over sigma with the right Haar prior d sigma / sigma,
    over the same with delta = 0. sigma = exp(tau), so d sigma / sigma = d tau; tau runs over
    the range where the integrands are not negligible (below 1e-13 of their peak outside)."""
    y = [float(value) - mean for value in values]
    n, g = len(y), effect_size ** 2
    middle = 0.5 * math.log(sum(value * value for value in y) / n)

    def log_likelihood(delta: float, tau: float) -> float:  # sum of ln N(y_i; delta sigma, sigma^2)
        sigma = math.exp(tau)
        return (-0.5 * n * math.log(2 * math.pi) - n * tau
                - 0.5 * sum((value - delta * sigma) ** 2 for value in y) / sigma ** 2)

    def mixed(delta: float, tau: float) -> float:
        return (math.exp(log_likelihood(delta, tau) - 0.5 * delta * delta / g)
                / math.sqrt(2 * math.pi * g))

    low, high = middle - 8.0, middle + 5.0 + 40.0 / n
    numerator = integrate.dblquad(mixed, low, high, -math.inf, math.inf,
                                  epsabs=0, epsrel=1e-10)[0]
    denominator = integrate.quad(lambda tau: math.exp(log_likelihood(0.0, tau)), low, high,
                                 epsabs=0, epsrel=1e-12, limit=200)[0]
    return numerator / denominator


@pytest.mark.parametrize("values, offset, effect_size", [
    (DATA_SETS[0], 0.0, 1.0), (DATA_SETS[0], 0.7, 0.5), (DATA_SETS[1], -2.0, 1.0),
    (DATA_SETS[1], 0.7, 2.0), (DATA_SETS[2], 0.0, 0.5), (DATA_SETS[2], -2.0, 2.0),
    (DATA_SETS[3], -5.0, 1.0), (DATA_SETS[3], 0.3, 1.0)])
def test_closed_form_is_the_integral_of_its_definition(values, offset, effect_size) -> None:
    mean = float(np.mean(values)) + offset
    closed = math.exp(log_e_value(values, mean, effect_size))
    assert closed == pytest.approx(integrated_e_value(values, mean, effect_size), rel=1e-6)


@pytest.mark.parametrize("values", DATA_SETS)
def test_closed_form_is_the_t_statistic_form(values) -> None:
    # E = c^-1/2 [(1 + t^2/nu) / (1 + t^2/(nu c))]^(n/2), as Wang and Ramdas write it
    for mean, effect_size in ((0.0, 1.0), (0.9, 0.3), (-1.0, 3.0)):
        y = np.asarray(values) - mean
        n, nu, c = y.size, y.size - 1, 1 + y.size * effect_size ** 2
        t = y.mean() / (y.std(ddof=1) / math.sqrt(n))
        ratio = (1 + t * t / nu) / (1 + t * t / (nu * c))
        expected = -0.5 * math.log(c) + 0.5 * n * math.log(ratio)
        assert log_e_value(values, mean, effect_size) == pytest.approx(expected, rel=1e-12,
                                                                       abs=1e-12)


@pytest.mark.parametrize("pairs", [2, 3, 5, 10, 30])
@pytest.mark.parametrize("effect_size", [0.5, 1.0, 2.0])
def test_e_value_has_mean_one_under_the_null(pairs, effect_size) -> None:
    # Under Delta = m the t statistic has Student's t law with n - 1 degrees of freedom, and
    # E_n depends on the data only through t: its expectation must be exactly 1 (the
    # martingale starts at E_1 = 1). Data with a given t: a fixed base of mean 0 and SD 1.
    base = np.arange(pairs, dtype=float)
    base = (base - base.mean()) / base.std(ddof=1)

    def e_value(t: float) -> float:
        return math.exp(log_e_value(base + t / math.sqrt(pairs), 0.0, effect_size))

    law = stats.t(pairs - 1)
    mean = integrate.quad(lambda t: e_value(t) * law.pdf(t), -math.inf, math.inf,
                          epsabs=1e-11, limit=400)[0]
    assert mean == pytest.approx(1.0, abs=1e-7)


@pytest.mark.parametrize("values", DATA_SETS[1:] + [[3.0, 3.5, 2.5, 3.2, 2.9, 3.1, 3.3]])
@pytest.mark.parametrize("rule", [DecideRule(), DecideRule(alpha=0.2, effect_size=2.0),
                                  DecideRule(alpha=0.01, effect_size=3.0)])
def test_interval_ends_are_where_the_e_value_reaches_one_over_alpha(values, rule) -> None:
    lower, upper = interval(values, rule)
    if not math.isfinite(lower):  # K >= c: E_n never reaches 1/alpha
        n, c = len(values), 1 + len(values) * rule.effect_size ** 2
        assert (math.sqrt(c) / rule.alpha) ** (2 / n) >= c
        return
    mean, spread = float(np.mean(values)), 1e3 * (1 + float(np.std(values)))
    level = math.log(1 / rule.alpha)

    def excess(m: float) -> float:
        return log_e_value(values, m, rule.effect_size) - level

    roots = (optimize.brentq(excess, mean - spread, mean, xtol=1e-14, rtol=1e-13),
             optimize.brentq(excess, mean, mean + spread, xtol=1e-14, rtol=1e-13))
    assert (lower, upper) == pytest.approx(roots, rel=1e-9, abs=1e-11)


def test_worked_example_with_exact_numbers() -> None:
    # d = [4, 6, 6, 8], alpha = 1/3, effect_size = sqrt(2), so g = 2:
    #   n = 4, nu = 3, mean = 6, deviations -2, 0, 0, 2, s^2 = 8/3
    #   c = 1 + 4 * 2 = 9, K = (sqrt(9) / (1/3))^(2/4) = 9^(1/2) = 3 < c
    #   r = (3 - 1) / (1 - 3/9) = 2 / (2/3) = 3
    #   radius = s sqrt(nu r / n) = sqrt(8/3 * 3 * 3 / 4) = sqrt(6)
    rule = DecideRule(alpha=1 / 3, effect_size=math.sqrt(2))
    assert radius_multiplier(4, rule) == pytest.approx(1.5, rel=1e-12)
    point = decide([4, 6, 6, 8], rule)
    assert point == SequencePoint(4, 6.0, pytest.approx(6 - math.sqrt(6), rel=1e-12),
                                  pytest.approx(6 + math.sqrt(6), rel=1e-12), ABOVE)
    # At m = 6 (t = 0): E = c^-1/2 = 1/3.
    assert log_e_value([4, 6, 6, 8], 6.0, math.sqrt(2)) == pytest.approx(-math.log(3), rel=1e-12)
    # At m = 2: y = [2, 4, 4, 6], mean 4, s^2 = 8/3, t^2 = 16 / (8/3 / 4) = 24, t^2/nu = 8:
    #   E = (1/3) [(1 + 8) / (1 + 8/9)]^2 = (1/3) (81/17)^2 = 2187/289
    assert math.exp(log_e_value([4, 6, 6, 8], 2.0, math.sqrt(2))) == pytest.approx(
        2187 / 289, rel=1e-12)
    # At the interval's end, t^2/nu = r = 3: E = (1/3) [(1 + 3) / (1 + 3/9)]^2 = (1/3) 3^2 = 3
    assert math.exp(log_e_value([4, 6, 6, 8], 6 + math.sqrt(6), math.sqrt(2))) == pytest.approx(
        3.0, rel=1e-12)


def test_worked_example_with_the_default_rule() -> None:
    # alpha = 0.05, effect_size = 1; d = [1, 2, 3, 4, 5]: mean 3, s^2 = 10/4 = 2.5
    #   n = 5: c = 6, K = (sqrt(6) / 0.05)^(2/5) = (20 sqrt 6)^(2/5) = 2400^(1/5) = 4.74288
    #   r = (K - 1) / (1 - K/6) = 3.74288 / 0.20952 = 17.8641,
    #   radius = sqrt(2.5) sqrt(4 r / 5) = sqrt(2 r) = sqrt(35.7282) = 5.97731
    #   so [-2.97731, 8.97731]: undecided; data + 6 (mean 9) is above, data - 9 (mean -6,
    #   upper end -0.02269) below.
    k = 2400 ** (1 / 5)
    radius = math.sqrt(2 * (k - 1) / (1 - k / 6))
    assert radius == pytest.approx(5.97731, abs=1e-5)
    data = np.array([1.0, 2, 3, 4, 5])
    assert interval(data, DecideRule()) == pytest.approx((3 - radius, 3 + radius), rel=1e-12)
    assert decide(data, DecideRule()).state == UNDECIDED
    assert decide(data + 6, DecideRule()).state == ABOVE
    assert decide(data - 9, DecideRule()).state == BELOW
    # n = 3 and n = 4 with this rule: K = 40^(2/3) = 11.70 >= c = 4, K = 44.72^(1/2) = 6.69
    # >= c = 5: the whole line, however clear the data.
    for values in ([10.0, 10.1, 10.2], [10.0, 10.1, 10.2, 10.1]):
        assert decide(values, DecideRule()) == SequencePoint(len(values), pytest.approx(
            float(np.mean(values))), -math.inf, math.inf, UNDECIDED)


def test_fewer_than_two_pairs_is_the_whole_line() -> None:
    assert decide([], DecideRule()) == SequencePoint(0, None, -math.inf, math.inf, UNDECIDED)
    assert decide([3.0], DecideRule(effect_size=100.0)) == SequencePoint(
        1, 3.0, -math.inf, math.inf, UNDECIDED)
    assert log_e_value([], 0.0, 1.0) == 0.0
    assert log_e_value([3.0], 0.0, 1.0) == 0.0


def test_zero_variance_is_a_point_or_the_whole_line() -> None:
    # n = 5 (K < c): the point [2, 2]; n = 3 (K >= c): the whole line; no division by zero
    assert decide([2.0] * 5, DecideRule()) == SequencePoint(5, 2.0, 2.0, 2.0, ABOVE)
    assert decide([-2.0] * 5, DecideRule()).state == BELOW
    assert decide([2.0] * 3, DecideRule()) == SequencePoint(3, 2.0, -math.inf, math.inf, UNDECIDED)
    # all zero: the degenerate point [0, 0] is the one "within" a min_effect of 0
    assert decide([0.0] * 5, DecideRule()) == SequencePoint(5, 0.0, 0.0, 0.0, WITHIN)
    # E at m off the point: rho = 1, E = c^((n-1)/2) = 6^2 = 36; at m on it: taken as 1
    assert math.exp(log_e_value([2.0] * 5, 1.0, 1.0)) == pytest.approx(36.0, rel=1e-12)
    assert log_e_value([2.0] * 5, 2.0, 1.0) == 0.0


def test_states_and_within_checked_first() -> None:
    tight = [0.01, -0.02, 0.015, 0.0, -0.01, 0.005]
    assert decide(tight, DecideRule(min_effect=0.5)).state == WITHIN
    assert decide(tight, DecideRule()).state == UNDECIDED
    above = [1.5, 1.4, 1.6, 1.5, 1.45, 1.55]
    assert decide(above, DecideRule()).state == ABOVE
    lower, upper = interval(above, DecideRule())
    assert 0 < lower < upper < 3  # inside [-3, 3] and above 0: within wins
    assert decide(above, DecideRule(min_effect=3.0)).state == WITHIN
    assert decide([-value for value in above], DecideRule()).state == BELOW
    assert set(STATES) == {UNDECIDED, ABOVE, BELOW, WITHIN}


def test_as_json_writes_infinities_as_none() -> None:
    assert decide([1.0, 2.0], DecideRule()).as_json() == {
        "pairs": 2, "mean": 1.5, "lower": None, "upper": None, "state": UNDECIDED}
    assert decide([2.0] * 5, DecideRule()).as_json() == {
        "pairs": 5, "mean": 2.0, "lower": 2.0, "upper": 2.0, "state": ABOVE}


def test_sequence_and_first_decision() -> None:
    data = [1.0, 1.2, 0.9, 1.1, 1.0, 1.05, 0.95, 1.1, 1.0, 0.9]
    points = sequence(data, DecideRule())
    assert [point.pairs for point in points] == list(range(2, 11))
    assert points[4] == decide(data[:6], DecideRule())
    assert [p.pairs for p in sequence(data[:6], DecideRule(), [3, 5, 7, 9])] == [3, 5]
    rounds = seed_rounds(3, 2, 10)
    chosen = first_decision(data, DecideRule(), rounds)
    assert chosen == decide(data[:5], DecideRule()) and chosen.state == ABOVE
    noise = [0.3, -0.5, 0.1, 0.4, -0.2, -0.1, 0.6, -0.4, 0.0, 0.2]
    last = first_decision(noise, DecideRule(), rounds)
    assert last == decide(noise, DecideRule()) and last.state == UNDECIDED
    assert first_decision(noise[:8], DecideRule(), rounds).pairs == 7  # the last round at hand
    early = first_decision([5.0, 5.0], DecideRule(effect_size=100.0), rounds)
    assert early.pairs == 2 and early.state == UNDECIDED  # before the first round
    with pytest.raises(ValueError, match="increasing"):
        sequence(data, DecideRule(), [5, 3])
    with pytest.raises(ValueError, match="finite"):
        decide([1.0, math.nan, 2.0], DecideRule())


def test_seed_rounds() -> None:
    assert seed_rounds(3, 2, 10) == [3, 5, 7, 9, 10]
    assert seed_rounds(3, 2, 9) == [3, 5, 7, 9]
    assert seed_rounds(4, 10, 4) == [4]
    assert seed_rounds(2, 1, 4) == [2, 3, 4]
    for arguments, words in (((1, 2, 10), "start_seeds"), ((3, 0, 10), "add_seeds"),
                             ((5, 2, 4), "max_seeds")):
        with pytest.raises(ValueError, match=words):
            seed_rounds(*arguments)


def test_state_text() -> None:
    assert state_text(ABOVE, "bidi_ens_td_lambda", "no_critic") == "bidi_ens_td_lambda > no_critic"
    assert state_text(BELOW, "A", "B") == "A < B"
    assert state_text(WITHIN, "A", "B") == "within the smallest effect"
    assert state_text(UNDECIDED, "A", "B") == "undecided"
    with pytest.raises(ValueError, match="unknown decision state"):
        state_text("maybe", "A", "B")


@pytest.mark.parametrize("arguments, words", [
    ({"alpha": 0.0}, "alpha must be"), ({"alpha": 1.0}, "alpha must be"),
    ({"alpha": math.nan}, "alpha must be"), ({"min_effect": -0.1}, "min_effect must be"),
    ({"min_effect": math.inf}, "min_effect must be"), ({"effect_size": 0.0}, "effect_size must be"),
    ({"effect_size": -1.0}, "effect_size must be"), ({"alpha": "0.05"}, "alpha must be")])
def test_rule_errors_name_the_fix(arguments, words) -> None:
    with pytest.raises(ValueError, match=words):
        DecideRule(**arguments)
    DecideRule(alpha=0.5, min_effect=0.0, effect_size=0.1).check()  # a good rule is quiet
    with pytest.raises(ValueError, match="effect_size must be"):
        log_e_value([1.0, 2.0], 0.0, 0.0)
