"""Dirichlet sampling from counter-based streams, and the CEM's smoothed Dirichlet fit (SPEC 2).

Sampling
--------
``sample_into(alpha, seed, out)`` fills out[n, o, :] (n < count = out.shape[0]) with draws of
Dir(alpha_o), from the SplitMix64 stream ``seed`` (common/rng.py): raw draw i is the 64-bit
z_i = mix64(seed + (i + 1) GOLDEN_GAMMA) (mod 2^64), and a uniform from a raw draw z is
(z >> 11) 2^-53 (so the uniform of z_i is ``common.rng.uniform(seed, i)``). The draws, exactly:

- Component q = (n O + o) K + k of the call (sample n, observation o, action k) owns raw draws
  (q << 32) + i, i = 0, 1, 2, ..., and takes them in that order, "next draw" below. (Every
  attempt of G succeeds with probability above 0.9, so 2^32 draws are never needed.) So the
  components are independent, the order of computing them changes nothing, and the first
  samples of a call do not depend on count. tests/reference_cem.py replays it this way.
- normal(), a 256-layer ziggurat (tables and their construction in coordinator/gamma.py):
  repeat { z = next raw draw; i = z & 255; j = z >> 12; x = j WIDTH[i], negated if bit 8 of z
  is set; if j < INNER[i]: return x; if i = 0 (the tail beyond R): repeat { a = -ln(1 - next
  uniform) / R; b = -ln(1 - next uniform) } until b + b > a a, return R + a (negated if bit 8
  is set); if HEIGHT[i] + next uniform (HEIGHT[i + 1] - HEIGHT[i]) < exp(-0.5 (x x)): return x }.
- G(b), b >= 1, returns a Gamma(b) variate and w (Marsaglia and Tsang 2000, with a squeeze
  without logarithms; its proof is in coordinator/gamma.py): d = b - 1/3, c = 1 / sqrt(9 d);
  repeat { repeat { x = normal(); t = c x; v = 1 + t } until v > 0; s = 1 + (3 d) ((t t) (t t))
  (-0.25 + t (0.2 - t kappa)), kappa = 1/6 for t >= 0, 1/3 for -0.5 <= t < 0, 2/3 for
  -0.75 <= t < -0.5, and s = -inf for t < -0.75; v = v v v; u = next uniform; if u < s: return
  d v, w = (s - u) / s; if ln u < 0.5 (x x) + d (1 - v + ln v): return d v, w = 1 - next
  uniform }. Given x, u is uniform on [0, s) after the squeeze, and a fresh draw follows the
  log test, so w is uniform on (0, 1] and independent of the variate (and w >= 2^-53).
- alpha_k >= 1: g_k = G(alpha_k). alpha_k < 1 (boosted): Gamma(a) = Gamma(a + 1) U^(1/a), U = w
  of G(alpha_k + 1), in log space: (g'_k, w_k) = G(alpha_k + 1), e_k = ln(w_k) (1 / alpha_k)
  (finite, <= 0). With M = max_k e_k (e_k = 0 for unboosted components, so M = 0 if the row has
  one), g_k = g'_k exp(e_k - M): the component with e_k = M keeps g_k = g'_k > 0, so tiny alphas
  cannot give 0/0.
- p_k = g_k (1 / total), total = 0 + g_0 + g_1 + ... in k order.

All arithmetic is in doubles, in the order written, 1/3 is 1.0 / 3.0, and ln and exp are
coordinator/special.py's portable log and exp (fdlibm's, not the platform's libm): a draw is
the same double on every machine. Invariants: every entry is finite and >= 0, every row has an
entry > 0 and sums to 1 within a few ulp (well inside 1e-12).

Fit
---
Per row (one population's observation), with t_k = [m_k + s (psi(alpha_old_k) - psi(A_old))]
/ (1 + s), solve psi(alpha_k) - psi(A) = t_k (A = sum alpha). This is the stationarity
condition of the convex L(alpha) = sum_k ln Gamma(alpha_k) - ln Gamma(A) - sum_k alpha_k t_k
(SPEC 2's objective divided by 1 + s, up to a constant), whose Hessian
diag(psi'(alpha_k)) - psi'(A) 1 1^T is diagonal plus rank one, so a Newton step costs O(K) by
Sherman-Morrison (Minka, "Estimating a Dirichlet distribution").

1. Newton from the warm start alpha_old. A step is taken whole, or halved up to twice, and only
   if alpha stays >= ALPHA_FLOOR and the largest residual |psi(alpha_k) - psi(A) - t_k| falls by
   the Armijo factor 1 - step/4. Warm started, this is 2 to 5 full steps.
2. Safeguard, used at most once per row, when no such step exists or Newton has not converged
   after NEWTON_PATIENCE steps (far from the solution, e.g. elites that disagree with alpha_old
   by orders of magnitude): the fixed-point equation of Minka's iteration
   alpha_k <- psi^-1(psi(A) + t_k), reduced to its one unknown A:
   g(A) = sum_k psi^-1(psi(A) + t_k) - A. g is strictly decreasing (g' = psi'(A) sum_k
   1/psi'(alpha_k) - 1 < 0 is the positive definiteness of the Hessian), positive for small A
   and negative for large A whenever a solution exists (sum_k exp(t_k) < 1), so a bracketed
   Newton-bisection on A always converges. Then Newton (1.) polishes.
3. Stop when the largest residual is below TOLERANCE, when the working precision is exhausted
   (no step passes after the safeguard, or the Newton step is below one ulp), or after
   MAX_ITERATIONS steps. After a stop below TOLERANCE, one last Newton step from the values at
   hand (no special-function calls) takes alpha to rounding level.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from coordinator.gamma import sample_into as sample_into  # the sampler, re-exported
from coordinator.special import digamma_trigamma, inverse_digamma

#: Stop when max_k |psi(alpha_k) - psi(A) - t_k| is below this.
TOLERANCE = 1e-12
#: Safety cap on Newton steps; warm started it needs 2 to 5.
MAX_ITERATIONS = 50
#: A Newton run that has not converged after this many steps hands over to the safeguard.
NEWTON_PATIENCE = 10
#: Lower bound kept on every alpha. In the CEM, t_k >= ln(tiny) ~ -744.4 keeps every alpha above
#: about 1e-3, so this never binds there; it only keeps arbitrary inputs finite: 1/alpha and
#: digamma(alpha) ~ -1/alpha stay below 1e300, and ln(w) / alpha (w >= 2^-53, |ln w| <= 36.8)
#: stays finite in the sampler.
ALPHA_FLOOR = 1e-300

_EPSILON = 2.220446049250313e-16


# -- sampling --------------------------------------------------------------------------------


def sample_dirichlet(alpha: np.ndarray, count: int, seed: np.uint64 | int) -> np.ndarray:
    """``count`` draws of one population: float64[count, O, K] from alpha float64[O, K] > 0."""
    alpha = np.ascontiguousarray(alpha, dtype=np.float64)
    if alpha.ndim != 2 or not np.all(alpha > 0) or not np.all(np.isfinite(alpha)):
        raise ValueError("alpha must be a finite, positive float64[O, K]")
    out = np.empty((count, *alpha.shape))
    sample_into(alpha, np.uint64(seed), out)
    return out


# -- fit ---------------------------------------------------------------------------------------


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _evaluate(
    alpha: np.ndarray, target: np.ndarray, residual: np.ndarray, compliance: np.ndarray
) -> tuple[float, float, float]:
    """residual_k = psi(alpha_k) - psi(A) - target_k and compliance_k = 1 / psi'(alpha_k).

    Returns (A, psi'(A), max_k |residual_k|), the max being NaN if any residual is NaN.
    """
    total = 0.0
    for k in range(alpha.shape[0]):
        total += alpha[k]
    # psi and psi' of the alpha_k in one loop (it vectorises), into residual and compliance.
    for k in range(alpha.shape[0]):
        residual[k], compliance[k] = digamma_trigamma(alpha[k])
    psi_total, curvature_total = digamma_trigamma(total)
    largest = 0.0
    for k in range(alpha.shape[0]):
        compliance[k] = 1.0 / compliance[k]
        r = residual[k] - psi_total - target[k]
        residual[k] = r
        if not abs(r) <= largest:  # also lets a NaN through, so that it is never accepted
            largest = abs(r)
    return total, curvature_total, largest


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _fixed_point_gap(target: np.ndarray, total: float, alpha: np.ndarray) -> tuple[float, float]:
    """alpha_k = psi^-1(psi(total) + target_k); returns (g, g') = (sum alpha - total, d/dA)."""
    psi_total, curvature_total = digamma_trigamma(total)
    total_alpha = 0.0
    sum_inverse = 0.0
    for k in range(target.shape[0]):
        a = max(inverse_digamma(psi_total + target[k]), ALPHA_FLOOR)
        alpha[k] = a
        total_alpha += a
        sum_inverse += 1.0 / digamma_trigamma(a)[1]
    return total_alpha - total, curvature_total * sum_inverse - 1.0


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _solve_total(target: np.ndarray, total: float, alpha: np.ndarray) -> None:
    """Safeguard: the root A of g (see module docstring) from the guess ``total``, into alpha."""
    gap, slope = _fixed_point_gap(target, total, alpha)
    low = high = total
    # Bracket the root by factors of 4 (g > 0 below it, g < 0 above it).
    if gap > 0.0:
        while gap > 0.0 and high < 1e300:
            low = high
            high *= 4.0
            gap, slope = _fixed_point_gap(target, high, alpha)
        total = high
    else:
        while gap < 0.0 and low > 1e-300:
            high = low
            low *= 0.25
            gap, slope = _fixed_point_gap(target, low, alpha)
        total = low
    previous_step = high - low
    for _ in range(200):
        if gap == 0.0 or high - low <= 4.0 * _EPSILON * high:
            break
        if gap > 0.0:
            low = total
        else:
            high = total
        candidate = total - gap / slope if slope < 0.0 else math.nan
        # Newton inside the bracket while it at least halves the last step; else bisection
        # (geometric, since the bracket can span many orders of magnitude).
        if not (low < candidate < high) or abs(candidate - total) > 0.5 * previous_step:
            candidate = math.sqrt(low) * math.sqrt(high)
        previous_step = abs(candidate - total)
        if previous_step <= 2.0 * _EPSILON * total:
            break
        total = candidate
        gap, slope = _fixed_point_gap(target, total, alpha)


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _newton_direction(
    alpha: np.ndarray,
    residual: np.ndarray,
    compliance: np.ndarray,
    curvature_total: float,
    direction: np.ndarray,
) -> tuple[bool, bool]:
    """Solve (diag(1 / compliance) - psi'(A) 1 1^T) direction = residual by Sherman-Morrison.

    Returns (usable: the Hessian is positive definite in floating point and the direction
    finite, moves: some component changes by at least one ulp of alpha).
    """
    sum_compliance = 0.0
    sum_ratio = 0.0
    for k in range(alpha.shape[0]):
        sum_compliance += compliance[k]
        sum_ratio += residual[k] * compliance[k]
    denominator = 1.0 - curvature_total * sum_compliance
    shared = curvature_total * sum_ratio / denominator
    moves = False
    finite = True
    for k in range(alpha.shape[0]):
        direction[k] = (residual[k] + shared) * compliance[k]
        moves = moves or abs(direction[k]) >= _EPSILON * alpha[k]
        finite = finite and abs(direction[k]) < math.inf
    return denominator > 0.0 and finite, moves


@numba.njit(cache=True, nogil=True, error_model="numpy")
def solve_row(
    alpha_old: np.ndarray,
    mean_log: np.ndarray,
    smoothing: float,
    alpha: np.ndarray,
    work: np.ndarray,
) -> tuple[float, int, bool]:
    """Solve one row into alpha (float64[K]); work is float64[7, K] scratch.

    alpha_old, mean_log: float64[K]. Returns (final max residual, Newton steps, safeguard used).
    """
    n_actions = alpha_old.shape[0]
    # compliance = 1 / psi'(alpha_k): stored inverted because Newton only divides by psi'.
    target, residual, compliance = work[0], work[1], work[2]
    direction, trial, trial_residual, trial_compliance = work[3], work[4], work[5], work[6]
    total = 0.0
    for k in range(n_actions):
        total += alpha_old[k]
    for k in range(n_actions):
        residual[k], compliance[k] = digamma_trigamma(alpha_old[k])
    psi_total, curvature_total = digamma_trigamma(total)
    largest = 0.0
    for k in range(n_actions):
        compliance[k] = 1.0 / compliance[k]
        old_gap = residual[k] - psi_total
        target[k] = (mean_log[k] + smoothing * old_gap) / (1.0 + smoothing)
        alpha[k] = alpha_old[k]
        residual[k] = old_gap - target[k]
        if not abs(residual[k]) <= largest:
            largest = abs(residual[k])
    iterations = 0
    safeguarded = False
    while largest > TOLERANCE and iterations < MAX_ITERATIONS:
        iterations += 1
        usable, moves = _newton_direction(alpha, residual, compliance, curvature_total, direction)
        if usable and not moves:
            break  # the step would not move alpha: precision exhausted
        accepted = False
        if usable:
            step = 1.0
            for _ in range(3):
                positive = True
                for k in range(n_actions):
                    trial[k] = alpha[k] - step * direction[k]
                    positive = positive and trial[k] >= ALPHA_FLOOR
                if positive:
                    trial_total, trial_curvature_total, trial_largest = _evaluate(
                        trial, target, trial_residual, trial_compliance
                    )
                    if trial_largest <= (1.0 - 0.25 * step) * largest:
                        accepted = True
                        break
                step *= 0.5
        if not accepted or (iterations == NEWTON_PATIENCE and not safeguarded):
            if safeguarded:
                break  # Newton cannot improve on the safeguard's answer: precision exhausted
            safeguarded = True
            _solve_total(target, total, trial)
            trial_total, trial_curvature_total, trial_largest = _evaluate(
                trial, target, trial_residual, trial_compliance
            )
        for k in range(n_actions):
            alpha[k] = trial[k]
            residual[k] = trial_residual[k]
            compliance[k] = trial_compliance[k]
        total = trial_total
        curvature_total = trial_curvature_total
        largest = trial_largest
    if largest <= TOLERANCE:
        # One more Newton step, free (no special function is called): a residual r leaves an
        # error of about A r in alpha, and this step squares it, down to rounding. Unverified,
        # so only this deep in the quadratic region; the residual returned is the one before it.
        usable, moves = _newton_direction(alpha, residual, compliance, curvature_total, direction)
        if usable and moves:
            positive = True
            for k in range(n_actions):
                trial[k] = alpha[k] - direction[k]
                positive = positive and trial[k] >= ALPHA_FLOOR
            if positive:
                for k in range(n_actions):
                    alpha[k] = trial[k]
    return largest, iterations, safeguarded


@numba.njit(cache=True, nogil=True, error_model="numpy")
def solve_rows(
    alpha_old: np.ndarray, mean_log: np.ndarray, smoothing: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Solve every row of float64[R, K] inputs.

    Returns (alpha float64[R, K], max residual float64[R], Newton steps int64[R],
    safeguard used bool[R]).
    """
    rows, n_actions = alpha_old.shape
    alpha = np.empty((rows, n_actions))
    residual = np.empty(rows)
    iterations = np.empty(rows, dtype=np.int64)
    safeguarded = np.empty(rows, dtype=np.bool_)
    work = np.empty((7, n_actions))
    for row in range(rows):
        residual[row], iterations[row], safeguarded[row] = solve_row(
            alpha_old[row], mean_log[row], smoothing, alpha[row], work
        )
    return alpha, residual, iterations, safeguarded
