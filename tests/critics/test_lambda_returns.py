"""Forward and reverse lambda-returns (method §4.1): worked examples, lambda = 1 invariant, and
agreement with the pure-Python transcription in tests/references/plain_critics.py."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from bfc.coordinator.critics.returns import (
    forward_lambda_returns,
    forward_lambda_returns_columns,
    forward_lambda_returns_into,
    reverse_lambda_returns,
    reverse_lambda_returns_columns,
    reverse_lambda_returns_into,
)
from tests.references.plain_critics import forward_returns, reverse_returns
from tests.support.examples import examples

FAST = examples(60)

REWARDS = np.array([1.0, 0.0, 2.0])
# next_values[t] = v_{t+1}; the last entry is never read, so it is poison.
NEXT_VALUES = np.array([10.0, 20.0, np.nan])
# previous_values[t] = u_{t-1}; the first entry is never read.
PREVIOUS_VALUES = np.array([np.nan, 10.0, 20.0])


def test_forward_worked_example_half_lambda() -> None:
    # z_2 = r_2                           = 2
    # z_1 = r_1 + 0.5 v_2 + 0.5 z_2 = 0 + 10 + 1      = 11
    # z_0 = r_0 + 0.5 v_1 + 0.5 z_1 = 1 + 5 + 5.5     = 11.5
    z = forward_lambda_returns(REWARDS, NEXT_VALUES, 0.5)
    np.testing.assert_array_equal(z, [11.5, 11.0, 2.0])


def test_reverse_worked_example_half_lambda() -> None:
    # z_0 = 0
    # z_1 = r_0 + 0.5 u_0 + 0.5 z_0 = 1 + 5 + 0       = 6
    # z_2 = r_1 + 0.5 u_1 + 0.5 z_1 = 0 + 10 + 3      = 13
    z = reverse_lambda_returns(REWARDS, PREVIOUS_VALUES, 0.5)
    np.testing.assert_array_equal(z, [0.0, 6.0, 13.0])


def test_lambda_one_is_return_to_go_and_past_sum() -> None:
    # Return-to-go of [1, 0, 2]: [3, 2, 2]; rewards strictly before t: [0, 1, 1].
    forward = forward_lambda_returns(REWARDS, NEXT_VALUES, 1.0)
    reverse = reverse_lambda_returns(REWARDS, PREVIOUS_VALUES, 1.0)
    np.testing.assert_array_equal(forward, [3.0, 2.0, 2.0])
    np.testing.assert_array_equal(reverse, [0.0, 1.0, 1.0])
    np.testing.assert_array_equal(forward + reverse, [3.0, 3.0, 3.0])


def test_lambda_zero_is_one_step_bootstrap() -> None:
    # Forward z_t = r_t + v_{t+1}: [1 + 10, 0 + 20, 2]; reverse z_t = r_{t-1} + u_{t-1}:
    # [0, 1 + 10, 0 + 20].
    np.testing.assert_array_equal(
        forward_lambda_returns(REWARDS, NEXT_VALUES, 0.0), [11.0, 20.0, 2.0]
    )
    np.testing.assert_array_equal(
        reverse_lambda_returns(REWARDS, PREVIOUS_VALUES, 0.0), [0.0, 11.0, 20.0]
    )


def test_single_step() -> None:
    assert forward_lambda_returns(np.array([4.0]), np.array([np.nan]), 0.3)[0] == 4.0
    assert reverse_lambda_returns(np.array([4.0]), np.array([np.nan]), 0.3)[0] == 0.0


def test_into_forms_write_the_buffer() -> None:
    out = np.full(3, np.nan)
    forward_lambda_returns_into(REWARDS, NEXT_VALUES, 0.5, out)
    np.testing.assert_array_equal(out, [11.5, 11.0, 2.0])
    reverse_lambda_returns_into(REWARDS, PREVIOUS_VALUES, 0.5, out)
    np.testing.assert_array_equal(out, [0.0, 6.0, 13.0])


rewards_strategy = st.lists(st.integers(0, 4), min_size=1, max_size=100)


@FAST
@given(rewards=rewards_strategy, seed=st.integers(0, 2**32 - 1))
def test_lambda_one_forward_plus_reverse_is_score(rewards: list[int], seed: int) -> None:
    r = np.array(rewards, dtype=np.float64)
    values = np.random.default_rng(seed).normal(size=r.size) * 5  # ignored at lambda = 1
    total = forward_lambda_returns(r, values, 1.0) + reverse_lambda_returns(r, values, 1.0)
    np.testing.assert_allclose(total, r.sum(), rtol=0, atol=1e-12)


@FAST
@given(
    rewards=rewards_strategy,
    lam=st.floats(0.0, 1.0),
    seed=st.integers(0, 2**32 - 1),
)
def test_matches_reference(rewards: list[int], lam: float, seed: int) -> None:
    r = np.array(rewards, dtype=np.float64)
    values = np.random.default_rng(seed).normal(size=r.size) * 5
    np.testing.assert_allclose(
        forward_lambda_returns(r, values, lam),
        forward_returns(list(r), list(values), lam),
        rtol=1e-12,
        atol=1e-12,
    )
    np.testing.assert_allclose(
        reverse_lambda_returns(r, values, lam),
        reverse_returns(list(r), list(values), lam),
        rtol=1e-12,
        atol=1e-12,
    )


@pytest.mark.parametrize("function", [forward_lambda_returns, reverse_lambda_returns])
def test_returns_are_float64_of_same_length(function) -> None:
    z = function(np.zeros(100), np.zeros(100), 0.7)
    assert z.dtype == np.float64 and z.shape == (100,)


@FAST
@given(
    rewards=rewards_strategy,
    lam=st.floats(0.0, 1.0),
    columns=st.integers(1, 8),
    seed=st.integers(0, 2**32 - 1),
)
def test_columns_match_one_trajectory_at_a_time(
    rewards: list[int], lam: float, columns: int, seed: int
) -> None:
    r = np.array(rewards, dtype=np.float64)
    values = np.random.default_rng(seed).normal(size=(r.size, columns)) * 5
    forward = np.empty_like(values)
    reverse = np.empty_like(values)
    forward_lambda_returns_columns(r, values, lam, forward)
    reverse_lambda_returns_columns(r, values, lam, reverse)
    for c in range(columns):
        column = np.ascontiguousarray(values[:, c])
        np.testing.assert_array_equal(forward[:, c], forward_lambda_returns(r, column, lam))
        np.testing.assert_array_equal(reverse[:, c], reverse_lambda_returns(r, column, lam))
