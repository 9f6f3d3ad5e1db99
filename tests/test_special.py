"""coordinator/special.py against scipy.special (SPEC 2 needs psi, psi' and psi^-1)."""

from __future__ import annotations

import numba
import numpy as np
import pytest
from scipy import special

from coordinator import special as fast

# Arguments: every decade from 1e-300 to 1e300 densely, the region where the recurrence and the
# asymptotic series meet, and both sides of the positive root of psi.
ARGUMENTS = np.concatenate(
    [
        np.logspace(-300, 300, 60001),
        np.linspace(1e-3, 30.0, 30001),
        np.linspace(0.9, 2.1, 12001),
        1.4616321449683622 + np.linspace(-1e-6, 1e-6, 2001),
    ]
)


@numba.njit(cache=True)
def _both(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    psi = np.empty(x.shape[0])
    psi1 = np.empty(x.shape[0])
    for index in range(x.shape[0]):
        psi[index], psi1[index] = fast.digamma_trigamma(x[index])
    return psi, psi1


def relative_error(value: np.ndarray, reference: np.ndarray) -> np.ndarray:
    return np.abs(value - reference) / np.abs(reference)


def test_digamma_matches_scipy_to_1e_14() -> None:
    reference = special.digamma(ARGUMENTS)
    assert relative_error(fast.digamma_array(ARGUMENTS), reference).max() < 1e-14
    assert relative_error(_both(ARGUMENTS)[0], reference).max() < 1e-14


def test_digamma_near_its_root_keeps_relative_accuracy() -> None:
    # psi(x0 + h) ~ psi'(x0) h: the recurrence alone would lose everything here.
    x = 1.4616321449683622 + np.array([-1e-9, -1e-12, 1e-12, 1e-9, 1e-15, -1e-15])
    reference = special.digamma(x)
    assert relative_error(fast.digamma_array(x), reference).max() < 1e-13


def test_digamma_of_tiny_arguments_is_minus_reciprocal_minus_euler_gamma() -> None:
    x = np.array([1e-300, 1e-200, 1e-100, 1e-20, 1e-10])
    expected = -1.0 / x - fast.EULER_GAMMA + (np.pi**2 / 6.0) * x
    assert relative_error(fast.digamma_array(x), expected).max() < 1e-15


def test_trigamma_matches_scipy_to_1e_14() -> None:
    reference = special.polygamma(1, ARGUMENTS)
    finite = np.isfinite(reference)
    for values in (fast.trigamma_array(ARGUMENTS), _both(ARGUMENTS)[1]):
        # Below about 1.3e-154 the true value exceeds the largest double, in both.
        assert np.array_equal(np.isinf(values), ~finite)
        assert relative_error(values[finite], reference[finite]).max() < 1e-14


def test_inverse_digamma_inverts_digamma() -> None:
    x = np.logspace(-300, 300, 20001)
    y = special.digamma(x)
    recovered = fast.inverse_digamma_array(y)
    # The relative condition number of x given y is |y| / (x psi'(x)) (up to ~690 at 1e300).
    condition = np.abs(y) / (x * special.polygamma(1, x))
    assert (relative_error(recovered, x) / (1.0 + condition)).max() < 1e-14
    y = np.linspace(-50.0, 50.0, 10001)
    assert np.abs(special.digamma(fast.inverse_digamma_array(y)) - y).max() < 1e-13


def test_special_values() -> None:
    for function in (fast.digamma, fast.trigamma):
        for bad in (0.0, -1.0, -0.5, np.nan, -np.inf):
            assert np.isnan(function(bad))
    assert fast.digamma(np.inf) == np.inf
    assert fast.trigamma(np.inf) == 0.0
    assert fast.inverse_digamma(800.0) == np.inf
    assert np.isnan(fast.inverse_digamma(np.nan))


def test_root_taylor_coefficients_are_hurwitz_zeta_values() -> None:
    # c_k = (-1)^(k+1) zeta(k + 1, x0), stored highest degree first.
    x0 = fast._X0_HI + fast._X0_LO
    degrees = np.arange(len(fast._ROOT_TAYLOR), 0, -1)
    expected = (-1.0) ** (degrees + 1) * special.zeta(degrees + 1.0, x0)
    assert relative_error(fast._ROOT_TAYLOR, expected).max() < 1e-14
    assert abs(special.digamma(fast._X0_HI)) < 1e-15


@pytest.mark.parametrize("x", [1e-6, 0.3, 1.0, 7.999, 8.0, 1e6])
def test_scalar_and_array_versions_agree(x: float) -> None:
    assert fast.digamma(x) == fast.digamma_array(np.array([x]))[0]
    assert fast.trigamma(x) == fast.trigamma_array(np.array([x]))[0]
