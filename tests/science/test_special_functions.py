"""coordinator/science/special.py against scipy.special (method §2 needs psi, psi' and psi^-1)."""

from __future__ import annotations

from decimal import Context, Decimal, localcontext

import numba
import numpy as np
import pytest
from scipy import special

from bfc.common import portable_math
from bfc.coordinator.science import dirichlet_sampling as gamma
from bfc.coordinator.science import special as fast
from tests.references import cem as reference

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


@numba.njit(cache=True)
def _log_exp(x: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    logs = np.empty(x.shape[0])
    exps = np.empty(t.shape[0])
    for index in range(x.shape[0]):
        logs[index] = portable_math.log(x[index])
    for index in range(t.shape[0]):
        exps[index] = portable_math.exp(t[index])
    return logs, exps


def _log_exp_arguments() -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(12)
    x = np.concatenate(
        [
            rng.random(100_000),
            np.exp(rng.uniform(-708.0, 709.0, 100_000)),
            1.0 + rng.normal(0.0, 1e-9, 2000),
            np.array([2.0**-1022, 2.0**-53, 0.5, 1.0 - 2.0**-53, 1.0, 2.0, 1.7e308]),
        ]
    )
    t = np.concatenate(
        [-745.0 * rng.random(100_000), -rng.random(20_000) * 1e-6, np.array([0.0, -0.0, -1.0])]
    )
    return x, t


def test_portable_log_and_exp_are_within_one_ulp() -> None:
    x, t = _log_exp_arguments()
    logs, exps = _log_exp(x, t)
    assert np.all(np.abs(logs - np.log(x)) <= np.spacing(np.abs(np.log(x))))
    normal = np.exp(t) > 2.3e-308  # below, the result is subnormal: compare absolutely
    assert np.all(np.abs(exps - np.exp(t))[normal] <= np.spacing(np.exp(t))[normal])
    assert np.all(np.abs(exps - np.exp(t))[~normal] <= 2.0**-1074)
    special_values = _log_exp(np.array([0.0]), np.array([0.0, -745.2, -800.0, -1e300, -np.inf]))
    assert special_values[0][0] == -np.inf
    assert list(special_values[1]) == [1.0, 0.0, 0.0, 0.0, 0.0]


def test_portable_log_and_exp_equal_their_plain_python_transcription() -> None:
    x, t = _log_exp_arguments()
    logs, exps = _log_exp(x[::50], t[::50])
    assert [reference.log(float(value)) for value in x[::50]] == list(logs)
    assert [reference.exp(float(value)) for value in t[::50]] == list(exps)


@pytest.mark.parametrize("d", [2.0 / 3.0, 1.0, 7.0 / 6.0, 5.0, 1e4])
def test_the_gamma_squeeze_lies_below_the_acceptance_probability(d: float) -> None:
    # Accept iff ln u < 3 d psi(t), psi(t) = ln(1 + t) - t + t^2/2 - t^3/3 (dirichlet_sampling.py):
    # the squeeze s = 1 + 3 d L(t) must not exceed exp(3 d psi(t)), here at 40 digits.
    small = np.geomspace(1e-6, 0.1, 200)
    with localcontext(Context(prec=40)):
        for t in np.concatenate([np.linspace(-0.75, 3.0, 3001), small, -small]):
            exact = Decimal(float(t))
            psi = (1 + exact).ln() - exact + exact**2 / 2 - exact**3 / 3
            assert gamma._squeeze(d, float(t)) == reference.squeeze(d, float(t))
            squeeze = Decimal(reference.squeeze(d, float(t)))
            # Up to the rounding of the double squeeze (it tends to 1 as t -> 0).
            assert squeeze <= (3 * Decimal(d) * psi).exp() * (1 + Decimal(1e-15)), t
    assert reference.squeeze(d, -0.7500001) == -np.inf
