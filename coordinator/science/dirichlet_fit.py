"""Dirichlet sampling from counter-based streams, and the CEM's smoothed Dirichlet fit (method §2).

Sampling
--------
``sample_into(alpha, seed, out)`` fills out[n, o, :] (n < count = out.shape[0]) with draws of
Dir(alpha_o) from the SplitMix64 stream ``seed`` (common/rng.py): raw draw i is the 64-bit
z_i = mix64(seed + (i + 1) GOLDEN_GAMMA) (mod 2^64), and the uniform of a raw draw z is
(z >> 11) 2^-53 (for z_i, ``bfc.common.rng.uniform(seed, i)``). The draws, exactly:

- Component q = (n O + o) K + k (sample n, observation o, action k) owns raw draws (q << 32) + i,
  i = 0, 1, 2, ..., and takes them in that order ("next" below; each attempt of G succeeds with
  probability above 0.9, so it never needs 2^32). Components are thus independent, the order of
  computing them changes nothing, and a call's first samples do not depend on count.
- normal(), a 256-layer ziggurat (tables and their construction in science/dirichlet_sampling.py):
  repeat { z = next raw draw; i = z & 255; j = z >> 12; x = j WIDTH[i], negated if bit 8 of z
  is set; if j < INNER[i]: return x; if i = 0 (the tail beyond R): repeat { a = -ln(1 - next
  uniform) / R; b = -ln(1 - next uniform) } until b + b > a a, return R + a (negated if bit 8
  is set); if HEIGHT[i] + next uniform (HEIGHT[i + 1] - HEIGHT[i]) < exp(-0.5 (x x)): return x }.
- G(b), b >= 1: a Gamma(b) variate and w (Marsaglia and Tsang 2000, with a squeeze without
  logarithms, proved in dirichlet_sampling.py). d = b - 1/3, c = 1 / sqrt(9 d); repeat { repeat
  { x = normal(); t = c x; v = 1 + t } until v > 0; s = 1 + (3 d) [((t t) (t t)) (-0.25 + t (0.2
  - t kappa))], kappa = 1/6 for t >= 0, 1/3 for -0.5 <= t < 0, 2/3 for -0.75 <= t < -0.5, and
  s = -inf for t < -0.75; v = v v v; u = next uniform; if u < s: return d v, w = (s - u) / s;
  if ln u < 0.5 (x x) + d (1 - v + ln v): return d v, w = 1 - next uniform }. Given x, u is
  uniform on [0, s) after the squeeze, and w after the log test is a fresh draw: w is uniform
  on (0, 1], independent of the variate, and >= 2^-53.
- alpha_k >= 1: g_k = G(alpha_k). alpha_k < 1 (boosted): Gamma(a) = Gamma(a + 1) U^(1/a) with
  U = w, in log space: (g'_k, w_k) = G(alpha_k + 1), e_k = ln(w_k) (1 / alpha_k) (finite, <= 0);
  with M = max_k e_k (e_k = 0 unboosted, so M = 0 if the row has such a component),
  g_k = g'_k exp(e_k - M). The component with e_k = M keeps g_k = g'_k > 0: no 0/0.
- p_k = g_k (1 / total), total = 0 + g_0 + g_1 + ... in k order.

Doubles throughout, in the order written, 1/3 = 1.0 / 3.0; ln and exp are common/portable_math.py's
portable log and exp (fdlibm's), not libm: a draw is the same double on every machine.
tests/references/cem.py replays it. Every entry is finite and >= 0, every row has an entry > 0
and sums to 1 within a few ulp (well inside 1e-12).

Fit
---
Per row (one population's observation), with t_k = [m_k + s (psi(alpha_old_k) - psi(A_old))]
/ (1 + s), solve psi(alpha_k) - psi(A) = t_k (A = sum alpha): the stationarity condition of the
convex L(alpha) = sum_k ln Gamma(alpha_k) - ln Gamma(A) - sum_k alpha_k t_k (method §2's objective
over 1 + s, up to a constant), whose Hessian diag(psi'(alpha_k)) - psi'(A) 1 1^T is diagonal
plus rank one: a Newton step costs O(K) (Sherman-Morrison; Minka, "Estimating a Dirichlet
distribution").

1. Newton from the warm start alpha_old. A step is taken whole, or halved up to twice, and only
   if alpha stays >= ALPHA_FLOOR and the largest residual |psi(alpha_k) - psi(A) - t_k| falls by
   the Armijo factor 1 - step/4. Warm started, this is 2 to 5 full steps.
2. Safeguard, used at most once per row, when no such step exists or Newton has not converged
   after NEWTON_PATIENCE steps (e.g. elites that disagree with alpha_old by orders of
   magnitude): the fixed point of Minka's alpha_k <- psi^-1(psi(A) + t_k), reduced to its one
   unknown A: g(A) = sum_k psi^-1(psi(A) + t_k) - A is strictly decreasing (g' = psi'(A) sum_k
   1/psi'(alpha_k) - 1 < 0 is the Hessian's positive definiteness), positive for small A and
   negative for large A whenever a solution exists (sum_k exp(t_k) < 1), so a bracketed
   Newton-bisection on A converges. Then Newton (1.) polishes.
3. Stop when the largest residual is below TOLERANCE, when the working precision is exhausted
   (no step passes after the safeguard, or the Newton step is below one ulp), or after
   MAX_ITERATIONS steps. After a stop below TOLERANCE, one last Newton step from the values at
   hand (no special-function calls) takes alpha to rounding level.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from bfc.coordinator.science.cem_state import ALPHA_FLOOR
from bfc.coordinator.science.dirichlet_sampling import (
    sample_into as sample_into,  # the sampler, re-exported
)
from bfc.coordinator.science.special import digamma_trigamma, inverse_digamma

#: Stop when max_k |psi(alpha_k) - psi(A) - t_k| is below this.
TOLERANCE = 1e-12
#: Safety cap on Newton steps; warm started it needs 2 to 5.
MAX_ITERATIONS = 50
#: A Newton run that has not converged after this many steps hands over to the safeguard.
NEWTON_PATIENCE = 10
#: ALPHA_FLOOR, the lower bound kept on every alpha, is science/cem_state.py's (the state's rule).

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


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _psi_psi1(points: np.ndarray, psi: np.ndarray, psi1: np.ndarray) -> None:
    """psi and psi' of every entry of float64[n, m] points (a loop that vectorises)."""
    flat_points = points.reshape(points.size)
    flat_psi, flat_psi1 = psi.reshape(psi.size), psi1.reshape(psi1.size)
    for i in range(flat_points.shape[0]):
        flat_psi[i], flat_psi1[i] = digamma_trigamma(flat_points[i])


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _psi_at(alpha: np.ndarray) -> np.ndarray:
    """float64[3, K + 1]: the alpha_k and A = sum alpha (last); psi there; psi' there."""
    n_actions = alpha.shape[0]
    values = np.zeros((3, n_actions + 1))
    for k in range(n_actions):
        values[0, k] = alpha[k]
        values[0, n_actions] += alpha[k]
    _psi_psi1(values[0:1], values[1:2], values[2:3])
    return values


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _residuals(
    psi: np.ndarray, psi1: np.ndarray, psi_total: float, target: np.ndarray, out: np.ndarray
) -> float:
    """out[0, k] = psi_k - psi(A) - t_k, out[1, k] = 1 / psi'_k; returns max_k |out[0, k]|."""
    largest = 0.0
    for k in range(target.shape[0]):
        out[1, k] = 1.0 / psi1[k]
        r = psi[k] - psi_total - target[k]
        out[0, k] = r
        if not abs(r) <= largest:  # also lets a NaN through, so that it is never accepted
            largest = abs(r)
    return largest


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


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _start(
    alpha_old: np.ndarray, mean_log: np.ndarray, s: float, psi: np.ndarray, psi1: np.ndarray, work
) -> float:
    """A row's target, residual and compliance (work[0:3]) from psi, psi' at alpha_old and A_old
    (psi, psi1: [K + 1], A_old last), smoothing s. Returns the largest residual."""
    n_actions = alpha_old.shape[0]
    for k in range(n_actions):
        old_gap = psi[k] - psi[n_actions]
        work[0, k] = (mean_log[k] + s * old_gap) / (1.0 + s)
    return _residuals(psi, psi1, psi[n_actions], work[0], work[1:3])


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _iterate(
    alpha: np.ndarray,
    total: float,
    curvature_total: float,
    largest: float,
    iterations: int,
    work: np.ndarray,
) -> tuple[float, int, bool]:
    """Steps 1 to 3 of the module docstring for one row, from its state after ``iterations``
    Newton steps (alpha, A = total, psi'(A), the largest residual; target, residual and
    compliance in work[0:3]). Returns (final max residual, Newton steps, safeguard used)."""
    n_actions = alpha.shape[0]
    # compliance = 1 / psi'(alpha_k): stored inverted because Newton only divides by psi'.
    target, residual, compliance = work[0], work[1], work[2]
    direction, trial, trial_residual, trial_compliance = work[3], work[4], work[5], work[6]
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
                    values = _psi_at(trial)
                    trial_largest = _residuals(
                        values[1], values[2], values[1, -1], target, work[5:7]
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
            values = _psi_at(trial)
            trial_largest = _residuals(values[1], values[2], values[1, -1], target, work[5:7])
        for k in range(n_actions):
            alpha[k] = trial[k]
            residual[k] = trial_residual[k]
            compliance[k] = trial_compliance[k]
        total, curvature_total, largest = values[0, -1], values[2, -1], trial_largest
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
    values = _psi_at(alpha_old)
    for k in range(alpha_old.shape[0]):  # not alpha[:] = alpha_old (cem.py's _update_kind)
        alpha[k] = alpha_old[k]
    largest = _start(alpha_old, mean_log, smoothing, values[1], values[2], work)
    n_actions = alpha_old.shape[0]
    return _iterate(alpha, values[0, n_actions], values[2, n_actions], largest, 0, work)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def solve_rows(
    alpha_old: np.ndarray, mean_log: np.ndarray, smoothing: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Solve every row of float64[R, K] inputs, row by row the numbers of :func:`solve_row`.

    Rows advance in lockstep while their Newton steps are whole (almost always), psi and psi'
    computed for all in one vectorised loop; a row whose step would be halved or safeguarded,
    or that stops, is finished by solve_row's loop from its state before that step. Returns
    (alpha float64[R, K], max residual float64[R], Newton steps int64[R], safeguard bool[R]).
    """
    rows, n_actions = alpha_old.shape
    alpha = alpha_old.copy()
    residual = np.empty(rows)
    iterations = np.zeros(rows, dtype=np.int64)
    safeguarded = np.zeros(rows, dtype=np.bool_)
    work = np.empty((rows, 7, n_actions))
    total = np.empty(rows)
    curvature_total = np.empty(rows)
    largest = np.empty(rows)
    # Points of evaluation (a row's alphas, then their sum) and psi, psi' there.
    points = np.zeros((rows, n_actions + 1))
    psi = np.empty((rows, n_actions + 1))
    psi1 = np.empty((rows, n_actions + 1))
    for row in range(rows):
        for k in range(n_actions):
            points[row, k] = alpha_old[row, k]
            points[row, n_actions] += alpha_old[row, k]
    _psi_psi1(points, psi, psi1)
    active = np.arange(rows)
    n_active = rows
    for row in range(rows):
        total[row] = points[row, n_actions]
        curvature_total[row] = psi1[row, n_actions]
        largest[row] = _start(
            alpha_old[row], mean_log[row], smoothing, psi[row], psi1[row], work[row]
        )
    while n_active > 0:
        # Each active row proposes its whole Newton step, or leaves the lockstep.
        n_trials = 0
        for index in range(n_active):
            row = active[index]
            state = work[row]
            if not (largest[row] > TOLERANCE and iterations[row] + 1 < NEWTON_PATIENCE):
                continue
            usable, moves = _newton_direction(
                alpha[row], state[1], state[2], curvature_total[row], state[3]
            )
            whole = usable and moves
            points[n_trials, n_actions] = 0.0
            for k in range(n_actions):
                state[4, k] = alpha[row, k] - state[3, k]
                whole = whole and state[4, k] >= ALPHA_FLOOR
                points[n_trials, k] = state[4, k]
                points[n_trials, n_actions] += state[4, k]
            if whole:
                active[n_trials] = row  # n_trials <= index: overwrites only rows already read
                n_trials += 1
        _psi_psi1(points[:n_trials], psi[:n_trials], psi1[:n_trials])
        n_active = 0
        for index in range(n_trials):
            row = active[index]
            state = work[row]
            trial_largest = _residuals(
                psi[index], psi1[index], psi[index, n_actions], state[0], state[5:7]
            )
            if trial_largest <= 0.75 * largest[row]:  # solve_row's test for a whole step
                iterations[row] += 1
                for k in range(n_actions):
                    alpha[row, k] = state[4, k]
                    state[1, k] = state[5, k]
                    state[2, k] = state[6, k]
                total[row] = points[index, n_actions]
                curvature_total[row] = psi1[index, n_actions]
                largest[row] = trial_largest
                active[n_active] = row
                n_active += 1
    for row in range(rows):
        residual[row], iterations[row], safeguarded[row] = _iterate(
            alpha[row], total[row], curvature_total[row], largest[row], iterations[row], work[row]
        )
    return alpha, residual, iterations, safeguarded
