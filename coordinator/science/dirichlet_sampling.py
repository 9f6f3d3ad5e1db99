"""The Dirichlet sampler of science/dirichlet_fit.py (whose docstring specifies its draws
exactly): Marsaglia-Tsang Gamma variates on ziggurat normals, in vectorised batches.

Ziggurat (Marsaglia and Tsang, "The ziggurat method for generating random variables", 2000):
256 layers of area v under f(x) = exp(-x^2 / 2), x >= 0: x_1 = R, y_1 = f(R), x_0 = v / y_1,
y_{i+1} = y_i + v / x_i and x_{i+1} = sqrt(-2 ln y_{i+1}) for i = 1..254, x_256 = 0, y_256 = 1.
Layer i is the box [0, x_i] x [y_i, y_{i+1}] (layer 0: [0, x_0] x [0, y_1], its part beyond R
standing for the tail). R and v close the recursion (x_255 (1 - y_255) = v, v = R f(R) + the
integral of f beyond R), solved offline to 70 digits. The recursion runs at import in Python's
decimal arithmetic at 40 digits (exp, ln, sqrt and division are correctly rounded there), each
entry rounded once to a double: the same bits on every platform, unlike a libm or numpy exp/log.
WIDTH[i] = x_i 2^-52, INNER[i] = floor(2^52 x_{i+1} / x_i) (INNER[255] = 0), HEIGHT[i] = y_i.

The squeeze. Marsaglia-Tsang accept iff ln u < x^2/2 + d (1 - v + ln v) = 3 d psi(t), t = c x,
psi(t) = ln(1 + t) - t + t^2/2 - t^3/3 = integral_0^t -s^3 / (1 + s) ds <= 0. For t >= 0,
-s^3/(1 + s) >= -s^3 + s^4 - s^5 gives psi(t) >= -t^4/4 + t^5/5 - t^6/6; for -3/4 <= t < 0,
-psi(t) = sum_{k>=4} |t|^k / k <= |t|^4/4 + |t|^5/5 + |t|^6 / (6 (1 - |t|)). So L(t) = t^4 (-1/4
+ t (1/5 - kappa t)) <= psi(t), kappa = 1/6, 1/3, 2/3 on t >= 0, [-1/2, 0), [-3/4, -1/2), and as
1 + y <= e^y, u < s = 1 + 3 d L(t) implies acceptance, without a logarithm. It takes 93.4 % of
first attempts at d = 2/3 and 96.5 % at d = 7/6 (Marsaglia-Tsang's 1 - 0.0331 x^4: 91.7 %).

Batches. Each component owns its draws, so the common case (an inner-box normal, then the
squeeze passes: 2 draws) is a branch-free loop that vectorises; the other 4 to 8 % go through
rounds of vectorised attempts (:func:`gamma_batch`), the ziggurat's tail through gamma_from.
"""

from __future__ import annotations

import math
from decimal import ROUND_FLOOR, Context, Decimal, localcontext

import numba
import numpy as np

from bfc.common.portable_math import exp, log
from bfc.common.rng import GOLDEN_GAMMA, draw64, mix64

ZIGGURAT_LAYERS = 256
#: R and v of the 256-layer normal ziggurat, to 40 digits.
ZIGGURAT_R = Decimal("3.654152885361008771645429720399515762974854599574")
ZIGGURAT_V = Decimal("0.004928673233974655347361775402336028069135384706")


def ziggurat_tables() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ZIGGURAT_WIDTH, ZIGGURAT_INNER, ZIGGURAT_HEIGHT) as the module docstring constructs them."""
    r, v, n = ZIGGURAT_R, ZIGGURAT_V, ZIGGURAT_LAYERS
    with localcontext(Context(prec=40)):
        x = [Decimal(0)] * (n + 1)
        y = [Decimal(1)] * (n + 1)
        x[1] = r
        y[1] = (-r * r / 2).exp()
        x[0] = v / y[1]
        y[0] = Decimal(0)  # layer 0 reaches down to 0
        for i in range(1, n - 1):
            y[i + 1] = y[i] + v / x[i]
            x[i + 1] = (-2 * y[i + 1].ln()).sqrt()
        scale = Decimal(2) ** 52
        width = np.array([float(x[i] / scale) for i in range(n)])
        inner = np.array(
            [int((scale * x[i + 1] / x[i]).to_integral_value(ROUND_FLOOR)) for i in range(n)],
            dtype=np.uint64,
        )
        height = np.array([float(value) for value in y])
    for array in (width, inner, height):
        array.flags.writeable = False
    return width, inner, height


ZIGGURAT_WIDTH, ZIGGURAT_INNER, ZIGGURAT_HEIGHT = ziggurat_tables()
ZIGGURAT_TAIL = float(ZIGGURAT_R)
#: Component q of a sampling call owns raw draws (q << 32) + i, i = 0, 1, ...
COMPONENT_SHIFT = np.uint64(32)
# mix64's arguments of the first draws of consecutive components differ by this.
_COMPONENT_STEP = np.uint64((GOLDEN_GAMMA.item() << 32) % 2**64)

_ONE = np.uint64(1)
_LAYER_MASK = np.uint64(ZIGGURAT_LAYERS - 1)
_SIGN_BIT = np.uint64(1 << 8)
_TO_UNIT = 1.0 / 9007199254740992.0  # 2**-53
_ONE_THIRD = 1.0 / 3.0
_SIXTH = 1.0 / 6.0
_TWO_THIRDS = 2.0 / 3.0


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _raw(seed: np.uint64, counter: np.uint64) -> np.uint64:
    """Raw 64-bit draw ``counter`` of stream ``seed``."""
    return draw64(seed, counter)


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _unit(z: np.uint64) -> float:
    """The uniform double in [0, 1) of raw draw z (its top 53 bits)."""
    return float(np.int64(z >> np.uint64(11))) * _TO_UNIT


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _squeeze(d: float, t: float) -> float:
    """G's squeeze s = 1 + 3 d L(t), t = c x; -inf for t < -3/4."""
    t2 = t * t
    kappa = _SIXTH if t >= 0.0 else (_ONE_THIRD if t >= -0.5 else _TWO_THIRDS)
    bound = (t2 * t2) * (-0.25 + t * (0.2 - t * kappa)) if t >= -0.75 else -np.inf
    return 1.0 + (3.0 * d) * bound


@numba.njit(cache=True, nogil=True, error_model="numpy")
def gamma_from(d: float, c: float, seed: np.uint64, first: np.uint64) -> tuple[float, float]:
    """(G's variate, its w) from raw draws first, first + 1, ...: G written out plainly."""
    counter = first
    while True:
        while True:
            while True:  # one normal
                z = _raw(seed, counter)
                counter += _ONE
                layer = np.int64(z & _LAYER_MASK)
                j = z >> np.uint64(12)
                x = float(np.int64(j)) * ZIGGURAT_WIDTH[layer]
                negative = (z & _SIGN_BIT) != np.uint64(0)
                if negative:
                    x = -x
                if j < ZIGGURAT_INNER[layer]:
                    break
                if layer == 0:
                    while True:
                        a = -log(1.0 - _unit(_raw(seed, counter))) / ZIGGURAT_TAIL
                        b = -log(1.0 - _unit(_raw(seed, counter + _ONE)))
                        counter += np.uint64(2)
                        if b + b > a * a:
                            break
                    x = -(ZIGGURAT_TAIL + a) if negative else ZIGGURAT_TAIL + a
                    break
                low = ZIGGURAT_HEIGHT[layer]
                y = low + _unit(_raw(seed, counter)) * (ZIGGURAT_HEIGHT[layer + 1] - low)
                counter += _ONE
                if y < exp(-0.5 * (x * x)):
                    break
            t = c * x
            v = 1.0 + t
            if v > 0.0:
                break
        s = _squeeze(d, t)
        v = v * v * v
        u = _unit(_raw(seed, counter))
        counter += _ONE
        if u < s:
            return d * v, (s - u) / s
        if log(u) < 0.5 * (x * x) + d * (1.0 - v + log(v)):
            return d * v, 1.0 - _unit(_raw(seed, counter))


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _first_attempts(
    d: np.ndarray,
    c: np.ndarray,
    seed: np.uint64,
    component: int,
    value: np.ndarray,
    slack: np.ndarray,
    squeeze: np.ndarray,
    done: np.ndarray,
) -> None:
    """The common case of G(d[i], c[i]) for components component + i (all arrays [m]).

    done[i]: G took just its first 2 draws (an inner-box normal, the squeeze passed); then
    value[i] is G's variate and slack[i] / squeeze[i] = (s - u) / s its w. Else the rest is
    meaningless.
    """
    key = seed + ((np.uint64(component) << COMPONENT_SHIFT) + _ONE) * GOLDEN_GAMMA
    for i in range(d.shape[0]):
        first_key = key  # mix64's argument for the component's first draw
        key += _COMPONENT_STEP
        z = mix64(first_key)
        layer = z & _LAYER_MASK
        j = z >> np.uint64(12)
        x = float(np.int64(j)) * ZIGGURAT_WIDTH[layer]
        if (z & _SIGN_BIT) != np.uint64(0):
            x = -x
        t = c[i] * x
        v = 1.0 + t
        s = _squeeze(d[i], t)
        u = _unit(mix64(first_key + GOLDEN_GAMMA))
        done[i] = (j < ZIGGURAT_INNER[layer]) & (u < s)  # u < s implies t >= -3/4: v > 0
        value[i] = d[i] * (v * v * v)
        slack[i] = s - u
        squeeze[i] = s


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _attempts(
    d: np.ndarray,
    c: np.ndarray,
    seed: np.uint64,
    position: np.ndarray,
    value: np.ndarray,
    w: np.ndarray,
    state: np.ndarray,
) -> None:
    """One attempt of G(d[i], c[i]) from raw draw position[i] on, for every i (arrays [m]).

    An attempt starts where G draws a normal; G keeps nothing else between attempts. state[i]:
    0 accepted (value[i], w[i] set), 1 not (position[i] moved to G's next attempt), 2 the
    ziggurat's tail came up (left to gamma_from, position[i] kept). Branch-free.
    """
    for i in range(d.shape[0]):
        p = position[i]
        z = _raw(seed, p)
        layer = z & _LAYER_MASK
        j = z >> np.uint64(12)
        x = float(np.int64(j)) * ZIGGURAT_WIDTH[layer]
        if (z & _SIGN_BIT) != np.uint64(0):
            x = -x
        inner = j < ZIGGURAT_INNER[layer]
        low = ZIGGURAT_HEIGHT[layer]
        y = low + _unit(_raw(seed, p + _ONE)) * (ZIGGURAT_HEIGHT[layer + _ONE] - low)
        normal = inner | ((layer != np.uint64(0)) & (y < exp(-0.5 * (x * x))))
        after = p + (_ONE if inner else np.uint64(2))  # the draw after the normal's
        t = c[i] * x
        v = 1.0 + t
        s = _squeeze(d[i], t)
        u = _unit(_raw(seed, after))
        v3 = v * v * v
        squeezed = u < s
        logged = log(u) < 0.5 * (x * x) + d[i] * (1.0 - v3 + log(v3))
        accepted = normal & (v > 0.0) & (squeezed | logged)
        value[i] = d[i] * v3
        w[i] = (s - u) / s if squeezed else 1.0 - _unit(_raw(seed, after + _ONE))
        retry = p + np.uint64(2) if not normal else (after if v <= 0.0 else after + _ONE)
        tail = (not inner) & (layer == np.uint64(0))
        state[i] = 2 if tail else (0 if accepted else 1)
        position[i] = p if tail or accepted else retry


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _quick_attempts(
    d: np.ndarray,
    c: np.ndarray,
    seed: np.uint64,
    position: np.ndarray,
    value: np.ndarray,
    w: np.ndarray,
    state: np.ndarray,
) -> None:
    """The common case of an attempt from position[i] (as _first_attempts): state[i] 0 if it
    is accepted (value[i], w[i] set), else 1 (left to _attempts, from the same draw)."""
    for i in range(d.shape[0]):
        p = position[i]
        z = _raw(seed, p)
        layer = z & _LAYER_MASK
        j = z >> np.uint64(12)
        x = float(np.int64(j)) * ZIGGURAT_WIDTH[layer]
        if (z & _SIGN_BIT) != np.uint64(0):
            x = -x
        t = c[i] * x
        v = 1.0 + t
        s = _squeeze(d[i], t)
        u = _unit(_raw(seed, p + _ONE))
        value[i] = d[i] * (v * v * v)
        w[i] = (s - u) / s
        state[i] = 0 if (j < ZIGGURAT_INNER[layer]) & (u < s) else 1


@numba.njit(cache=True, nogil=True, error_model="numpy")
def gamma_batch(
    d: np.ndarray,
    c: np.ndarray,
    seed: np.uint64,
    first: np.ndarray,
    value: np.ndarray,
    w: np.ndarray,
) -> None:
    """value[i], w[i] = gamma_from(d[i], c[i], seed, first[i]) for every i (arrays [m]).

    Rounds of vectorised attempts on the components still open, full attempts and quick ones
    (the common case only) in turn; the components given are taken to have failed the common
    case at ``first``.
    """
    m = d.shape[0]
    index = np.arange(m)
    open_d = d.copy()
    open_c = c.copy()
    position = first.copy()
    trial_value = np.empty(m)
    trial_w = np.empty(m)
    state = np.empty(m, dtype=np.int64)
    full = True
    while m > 0:
        arguments = (open_d[:m], open_c[:m], seed, position[:m], trial_value[:m], trial_w[:m])
        if full:
            _attempts(*arguments, state[:m])
        else:
            _quick_attempts(*arguments, state[:m])
        kept = 0
        for k in range(m):
            i = index[k]
            if state[k] == 0:
                value[i] = trial_value[k]
                w[i] = trial_w[k]
            elif state[k] == 2:
                value[i], w[i] = gamma_from(open_d[k], open_c[k], seed, position[k])
            else:
                index[kept] = i
                open_d[kept] = open_d[k]
                open_c[kept] = open_c[k]
                position[kept] = position[k]
                kept += 1
        m = kept
        full = not full  # a full attempt leaves fresh ones open, a quick one unfinished ones


def sample_into(alpha: np.ndarray, seed: np.uint64 | int, out: np.ndarray) -> None:
    """Fill out (float64[count, O, K], C-contiguous) with count draws from Dir(alpha) (alpha
    float64[O, K] > 0), from Python: :func:`sample_into_kernel` on a writable C-contiguous
    alpha (a read-only one, such as a CemState's, is copied first). numba compiles one
    specialisation per argument type, read-only arrays included, and the kernel's compile is
    about 8 s of CPU: so every caller, compiled (science/cem.py) or not, shares one.
    """
    alpha = np.require(alpha, np.float64, ("C_CONTIGUOUS", "WRITEABLE"))
    sample_into_kernel(alpha, np.uint64(seed), out)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def sample_into_kernel(alpha: np.ndarray, seed: np.uint64, out: np.ndarray) -> None:
    """Fill out (float64[count, O, K]) with count draws from Dir(alpha) (alpha float64[O, K] > 0).

    Uses stream ``seed`` as coordinator/science/dirichlet_fit.py's module docstring lays out.
    Call it with a writable C-contiguous alpha and a C-contiguous out (:func:`sample_into`).
    """
    n_obs, n_actions = alpha.shape
    size = n_obs * n_actions
    count = out.shape[0]
    # Per component j = o K + k of a sample: G's constants; the boosted ones (alpha < 1) listed.
    d = np.empty(size)
    c = np.empty(size)
    boosted = np.empty(size, dtype=np.int64)
    inverse_alpha = np.empty(size)
    # Rows of boosted components only need M = max_k e_k (elsewhere M = 0); their components
    # are boosted[start:start + K], start in full_rows[:n_full].
    full_rows = np.empty(n_obs, dtype=np.int64)
    n_full = 0
    n_boosted = 0
    for o in range(n_obs):
        row_start = n_boosted
        for k in range(n_actions):
            j = o * n_actions + k
            shape = alpha[o, k]
            if shape < 1.0:
                boosted[n_boosted] = j
                inverse_alpha[n_boosted] = 1.0 / shape
                n_boosted += 1
                shape += 1.0
            d[j] = shape - _ONE_THIRD
            c[j] = 1.0 / math.sqrt(9.0 * d[j])
        if n_boosted - row_start == n_actions:
            full_rows[n_full] = row_start
            n_full += 1
    # Every component's variate (q = n O K + j): the common case sample by sample, then the
    # others of the call together.
    value = np.empty((count, size))
    slack = np.empty((count, size))
    squeeze = np.empty((count, size))
    done = np.empty((count, size), dtype=np.bool_)
    for n in range(count):
        _first_attempts(d, c, seed, n * size, value[n], slack[n], squeeze[n], done[n])
    flat_value, flat_slack, flat_squeeze = value.ravel(), slack.ravel(), squeeze.ravel()
    flat_done = done.ravel()
    pending = np.empty(count * size, dtype=np.int64)
    n_pending = 0
    for q in range(count * size):
        pending[n_pending] = q
        n_pending += not flat_done[q]
    pending = pending[:n_pending]
    open_value = np.empty(n_pending)
    open_w = np.empty(n_pending)
    open_first = pending.astype(np.uint64) << COMPONENT_SHIFT
    gamma_batch(d[pending % size], c[pending % size], seed, open_first, open_value, open_w)
    # Element loops, not fancy assignments from arrays (the same stores): numba compiles a
    # shape-mismatch error path with string formatting for each of those (bench/README.md).
    for i in range(n_pending):
        flat_value[pending[i]] = open_value[i]
        flat_slack[pending[i]] = open_w[i]
        flat_squeeze[pending[i]] = 1.0
    factor = np.empty(n_boosted)
    divisor = np.empty(n_boosted)
    for n in range(count):
        g = value[n]
        if n_boosted > 0:
            # g_k = g'_k exp(e_k - M) for the boosted components, gathered into factor.
            for i in range(n_boosted):
                factor[i] = slack[n, boosted[i]]
                divisor[i] = squeeze[n, boosted[i]]
            if n_full == 0:
                for i in range(n_boosted):
                    factor[i] = exp(log(factor[i] / divisor[i]) * inverse_alpha[i])
            else:
                for i in range(n_boosted):
                    factor[i] = log(factor[i] / divisor[i]) * inverse_alpha[i]
                for r in range(n_full):
                    start = full_rows[r]
                    largest = factor[start]
                    for i in range(start + 1, start + n_actions):
                        largest = max(largest, factor[i])
                    for i in range(start, start + n_actions):
                        factor[i] -= largest
                for i in range(n_boosted):
                    factor[i] = exp(factor[i])
            for i in range(n_boosted):
                g[boosted[i]] *= factor[i]
        for o in range(n_obs):
            row = o * n_actions
            total = 0.0
            for k in range(n_actions):
                total += g[row + k]
            scale = 1.0 / total
            for k in range(n_actions):
                out[n, o, k] = g[row + k] * scale
