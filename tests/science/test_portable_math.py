"""common/portable_math.py: select is exactly a ternary, trailing_zeros is the lowest set bit."""

from __future__ import annotations

import numba
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from bfc.common.portable_math import select, trailing_zeros
from tests.support.examples import examples

#: The first example compiles the kernels, so no per-example deadline.
QUICK = examples(200)


@numba.njit(cache=True)
def _select_int(condition: bool, a: int, b: int) -> int:
    return select(condition, a, b)


@numba.njit(cache=True)
def _select_float(condition: bool, a: float, b: float) -> float:
    return select(condition, a, b)


@numba.njit(cache=True)
def _trailing_zeros(value: int) -> int:
    return trailing_zeros(np.int64(value))


@QUICK
@given(st.booleans(), st.integers(-(2**63), 2**63 - 1), st.integers(-(2**63), 2**63 - 1))
def test_select_of_integers_is_the_ternary(condition: bool, a: int, b: int) -> None:
    assert _select_int(condition, a, b) == (a if condition else b)


@QUICK
@given(st.booleans(), st.floats(allow_nan=False), st.floats(allow_nan=False))
def test_select_of_floats_is_the_ternary_bit_for_bit(condition: bool, a: float, b: float) -> None:
    chosen = _select_float(condition, a, b)
    expected = a if condition else b
    assert np.float64(chosen).tobytes() == np.float64(expected).tobytes()  # keeps -0.0 apart


def test_select_refuses_operands_of_different_types() -> None:
    with pytest.raises(numba.core.errors.TypingError):
        numba.njit(lambda condition: select(condition, 1, 2.0))(True)


@QUICK
@given(st.integers(1, 2**63 - 1))
def test_trailing_zeros_is_the_index_of_the_lowest_set_bit(value: int) -> None:
    assert _trailing_zeros(value) == (value & -value).bit_length() - 1


def test_trailing_zeros_by_hand() -> None:
    assert [_trailing_zeros(v) for v in (1, 2, 3, 4, 0b10100, 2**62)] == [0, 1, 0, 2, 2, 62]
    assert _trailing_zeros(-(2**63)) == 63
    assert _trailing_zeros(0) == 64  # cttz without poison on zero: the width
