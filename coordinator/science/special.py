"""Digamma, trigamma and inverse digamma in numba, for the CEM's Dirichlet update (method §2).

The CEM solves psi(alpha_k) - psi(sum alpha) = target_k for 640 Dirichlet rows a generation, so
these functions sit on the hot path and are compiled scalar kernels (float64 -> float64).
Accuracy target: about 1e-14 relative over x in [1e-300, 1e300]
(tests/science/test_special_functions.py checks
them against scipy.special).

Method, for x > 0 (one kernel, :func:`digamma_trigamma`, gives psi and psi' together):

- the recurrence psi(x) = psi(x + 8) - sum_{i<8} 1/(x + i), psi'(x) = psi'(x + 8) +
  sum_{i<8} 1/(x + i)^2 for x < 8, always 8 steps, so that no branch depends on x and loops
  over the kernel vectorise; then the asymptotic series psi(x) ~ ln x - 1/(2x) -
  sum_k B_2k / (2k x^2k) and psi'(x) ~ 1/x + 1/(2x^2) + sum_k B_2k / x^(2k+1). Every trigamma
  term is positive, so nothing cancels. For tiny x the recurrence alone is right:
  psi(x) ~ -1/x - euler_gamma down to the smallest normal doubles (1/x overflows to -inf only
  below about 5.6e-309); psi' overflows (inf) below about 1.3e-154, as the true value does.
- digamma near its positive root x0 = 1.4616... (x, or x + 1 for x < 1, within 0.2 of it): a
  Taylor series in h = x - x0 (x0 held as two doubles, so that h is exact), because there the
  recurrence cancels catastrophically.
- inverse digamma: Minka's starting point ("Estimating a Dirichlet distribution", appendix C),
  then Newton steps on psi, kept positive.

The polynomials are evaluated by Estrin's scheme (pairs, then pairs of pairs): short dependency
chains matter more than the operation count here.

x <= 0 and NaN give NaN (the CEM never needs them); psi(+inf) = +inf, psi'(+inf) = 0.

The portable log and exp used with them are in common/portable_math.py.

Compiled with error_model="numpy" (IEEE results such as 1/0 = inf instead of Python's
ZeroDivisionError) and without fastmath: letting LLVM fuse multiply-adds would make alpha, and
through it every later sample of a run, depend on whether the host has FMA.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from bfc.common.portable_math import log

EULER_GAMMA = 0.57721566490153286061

# Positive root of digamma, x0 = 1.46163214496836234126265954232572132846819620400644...,
# split as X0_HI + X0_LO so that (x - X0_HI) - X0_LO is h to full precision (x - X0_HI is exact
# by Sterbenz's lemma in the window below).
_X0_HI = 1.4616321449683622
_X0_LO = 9.549995429965697e-17
_ROOT_WINDOW = 0.2

# Taylor coefficients of psi about x0: c_k = psi^(k)(x0) / k! = (-1)^(k+1) zeta(k+1, x0), k = 1..22,
# computed at 60 significant digits (Euler-Maclaurin for the Hurwitz zeta function, Python's
# decimal module). |c_k| ~ x0^-(k+1), so for |h| <= 0.2 the dropped terms are below 1e-17
# relative. Highest degree first, for Horner's rule.
_ROOT_TAYLOR = np.array(
    [
        -0.00016170622091974803,
        0.00023635601564027053,
        -0.0003454680251063077,
        0.000504953265834602,
        -0.0007380709389960052,
        0.0010788252019162967,
        -0.0015769367714301972,
        0.002305126326734928,
        -0.003369801655439328,
        0.004926781395729853,
        -0.007204534386356869,
        0.010538791616612175,
        -0.01542476590494896,
        0.022597648232218104,
        -0.03316112647484736,
        0.04880428816414311,
        -0.07219956125645471,
        0.10782405069126237,
        -0.16394270544240652,
        0.258499760955651,
        -0.4427631689835921,
        0.9676722454476212,
    ]
)

# Where the asymptotic series take over. At x = 8 the first dropped term of either series is
# below 1e-17 relative.
_ASYMPTOTIC_FROM = 8.0

# Bernoulli numbers B_2 .. B_22.
_BERNOULLI = np.array(
    [
        1.0 / 6.0,
        -1.0 / 30.0,
        1.0 / 42.0,
        -1.0 / 30.0,
        5.0 / 66.0,
        -691.0 / 2730.0,
        7.0 / 6.0,
        -3617.0 / 510.0,
        43867.0 / 798.0,
        -174611.0 / 330.0,
        854513.0 / 138.0,
    ]
)
# Asymptotic coefficients in powers of 1/x^2, highest first (Horner):
# digamma:  B_2k / (2k);  trigamma: B_2k.
_DIGAMMA_ASYMPTOTIC = np.array([_BERNOULLI[k] / (2 * k + 2) for k in range(10, -1, -1)])
_TRIGAMMA_ASYMPTOTIC = _BERNOULLI[::-1].copy()

_INVERSE_DIGAMMA_STEPS = 12


# -- psi and psi' ---------------------------------------------------------------------------

# The same coefficients lowest degree first, as tuples (constants to numba), for Estrin's scheme.
_ROOT_ASCENDING = tuple(float(value) for value in _ROOT_TAYLOR[::-1])
_DIGAMMA_ASCENDING = tuple(float(value) for value in _DIGAMMA_ASYMPTOTIC[::-1])
_TRIGAMMA_ASCENDING = tuple(float(value) for value in _TRIGAMMA_ASYMPTOTIC[::-1])
_RECURRENCE_STEPS = 8


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _estrin11(a: tuple, y: float) -> float:
    """a[0] + a[1] y + ... + a[10] y^10 by Estrin's scheme."""
    y2 = y * y
    y4 = y2 * y2
    low = (a[0] + a[1] * y) + (a[2] + a[3] * y) * y2
    high = (a[4] + a[5] * y) + (a[6] + a[7] * y) * y2
    top = (a[8] + a[9] * y) + a[10] * y2
    return (low + high * y4) + top * (y4 * y4)


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _estrin22(a: tuple, h: float) -> float:
    """a[0] + a[1] h + ... + a[21] h^21 by Estrin's scheme."""
    h2 = h * h
    h4 = h2 * h2
    h8 = h4 * h4
    q0 = (a[0] + a[1] * h) + (a[2] + a[3] * h) * h2
    q1 = (a[4] + a[5] * h) + (a[6] + a[7] * h) * h2
    q2 = (a[8] + a[9] * h) + (a[10] + a[11] * h) * h2
    q3 = (a[12] + a[13] * h) + (a[14] + a[15] * h) * h2
    q4 = (a[16] + a[17] * h) + (a[18] + a[19] * h) * h2
    q5 = a[20] + a[21] * h
    return ((q0 + q1 * h4) + (q2 + q3 * h4) * h8) + (q4 + q5 * h4) * (h8 * h8)


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def digamma_trigamma(x: float) -> tuple[float, float]:
    """(psi(x), psi'(x)) for x > 0 (float64) in one pass. NaN for x <= 0 or NaN.

    Branch-free (both the Taylor series and the asymptotic one are evaluated, the recurrence
    always takes 8 steps, masked for x >= 8), so that a loop over it vectorises; inlined.
    """
    small = x < 1.0
    recur = x < _ASYMPTOTIC_FROM
    first_inverse = 1.0 / x
    y = x
    psi_shift = 0.0
    trigamma_shift = 0.0
    for step in range(_RECURRENCE_STEPS):
        inverse = first_inverse if step == 0 else 1.0 / y
        psi_shift -= inverse if recur else 0.0
        trigamma_shift += inverse * inverse if recur else 0.0
        y = y + 1.0 if recur else y
    inverse = 1.0 / y
    inverse_square = inverse * inverse
    trigamma_series = _estrin11(_TRIGAMMA_ASCENDING, inverse_square)
    psi1 = inverse + inverse_square * (0.5 + trigamma_series * inverse) + trigamma_shift
    psi_series = _estrin11(_DIGAMMA_ASCENDING, inverse_square)
    psi = log(y) - 0.5 * inverse - psi_series * inverse_square + psi_shift
    # Near the root: psi(x) = psi(x + 1) - 1/x for x < 1, and x or x + 1 within the window.
    h = (x + 1.0 if small else x) - _X0_HI
    taylor_h = h - _X0_LO
    taylor = _estrin22(_ROOT_ASCENDING, taylor_h) * taylor_h + (-first_inverse if small else 0.0)
    psi = taylor if abs(h) < _ROOT_WINDOW else psi
    psi = psi if x < math.inf else math.inf
    psi1 = psi1 if x < math.inf else 0.0
    positive = x > 0.0
    return (psi if positive else math.nan), (psi1 if positive else math.nan)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def digamma(x: float) -> float:
    """psi(x) = d/dx ln Gamma(x) for x > 0 (float64). NaN for x <= 0 or NaN."""
    return digamma_trigamma(x)[0]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def trigamma(x: float) -> float:
    """psi'(x) for x > 0 (float64); +inf where it overflows (x < ~1.3e-154). NaN for x <= 0."""
    return digamma_trigamma(x)[1]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def inverse_digamma(y: float) -> float:
    """The x > 0 with psi(x) = y, for finite y (float64); +inf for y above ~709.8 (overflow)."""
    if y != y:
        return math.nan
    # Minka's start: psi(x) ~ ln(x - 1/2) for large x, psi(x) ~ -1/x - gamma for small x.
    if y >= -2.22:
        x = math.exp(y) + 0.5
    else:
        x = -1.0 / (y + EULER_GAMMA)
    if x == math.inf:
        return x
    for _ in range(_INVERSE_DIGAMMA_STEPS):
        # psi is increasing and concave, so from the left of the root Newton never overshoots;
        # from the right it can jump past 0, hence the clamp to a tenth of the current x.
        psi, psi1 = digamma_trigamma(x)
        step = (psi - y) / psi1
        x_new = max(x - step, 0.1 * x)
        if x_new == x:
            break
        x = x_new
    return x


@numba.njit(cache=True, nogil=True, error_model="numpy")
def digamma_array(x: np.ndarray) -> np.ndarray:
    """Elementwise :func:`digamma` of float64[n] (for tests and vector callers)."""
    out = np.empty(x.shape[0])
    for index in range(x.shape[0]):
        out[index] = digamma(x[index])
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def trigamma_array(x: np.ndarray) -> np.ndarray:
    """Elementwise :func:`trigamma` of float64[n]."""
    out = np.empty(x.shape[0])
    for index in range(x.shape[0]):
        out[index] = trigamma(x[index])
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def inverse_digamma_array(y: np.ndarray) -> np.ndarray:
    """Elementwise :func:`inverse_digamma` of float64[n]."""
    out = np.empty(y.shape[0])
    for index in range(y.shape[0]):
        out[index] = inverse_digamma(y[index])
    return out
