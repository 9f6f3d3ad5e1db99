"""Slow reference of the CEM (method §2), transcribed from docs/method.md and the docstrings
of coordinator/science/cem.py, science/dirichlet_fit.py and science/dirichlet_sampling.py.

Plain Python for the sampler, draw for draw: SplitMix64 on Python ints, the ziggurat tables
rebuilt from their documented construction (decimal arithmetic, as
science/dirichlet_sampling.py), and
fdlibm's log and exp on Python floats with struct for the bit operations, so that it gives the
same doubles as the kernels. numpy and scipy.special for the rest: the elite mean by
np.log(...).mean, the objective of method §2.2 written out with gammaln, and a row-by-row Newton
solver with a dense Hessian, np.linalg.solve and a line search on the objective. Used only by
tests, to
check the fast kernels.
"""

from __future__ import annotations

import math
import struct
from decimal import ROUND_FLOOR, Context, Decimal, localcontext

import numpy as np
from scipy.special import digamma, gammaln, polygamma

from bfc.common.parameters import DEFAULT_CEM, CemParameters

TINY = 5e-324  # smallest positive double
SMOOTHING = 10.0
N_ELITES = 25
N_SURVIVORS = 13
N_FRESH = 37


# -- sampling, draw for draw -------------------------------------------------------------------

MASK = (1 << 64) - 1
GOLDEN_GAMMA = 0x9E3779B97F4A7C15
ZIGGURAT_R = Decimal("3.654152885361008771645429720399515762974854599574")
ZIGGURAT_V = Decimal("0.004928673233974655347361775402336028069135384706")


def ziggurat_tables() -> tuple[list[float], list[int], list[float]]:
    """(width, inner, height) by the recursion of science/dirichlet_sampling.py's docstring."""
    with localcontext(Context(prec=40)):
        r, v = ZIGGURAT_R, ZIGGURAT_V
        x = {1: r}
        y = {0: Decimal(0), 1: (-r * r / 2).exp(), 256: Decimal(1)}
        x[0] = v / y[1]
        for i in range(1, 255):
            y[i + 1] = y[i] + v / x[i]
            x[i + 1] = (-2 * y[i + 1].ln()).sqrt()
        x[256] = Decimal(0)
        scale = Decimal(2) ** 52
        width = [float(x[i] / scale) for i in range(256)]
        inner = [int((scale * x[i + 1] / x[i]).to_integral_value(ROUND_FLOOR)) for i in range(256)]
        height = [float(y[i]) for i in range(257)]
    return width, inner, height


WIDTH, INNER, HEIGHT = ziggurat_tables()
TAIL = float(ZIGGURAT_R)
# fdlibm's e_log.c and e_exp.c.
LN2_HI, LN2_LO = float.fromhex("0x1.62e42fee00000p-1"), float.fromhex("0x1.a39ef35793c76p-33")
INVERSE_LN2 = float.fromhex("0x1.71547652b82fep+0")
LG = [0.0] + [
    float.fromhex(h)
    for h in """0x1.5555555555593p-1 0x1.999999997fa04p-2 0x1.2492494229359p-2
    0x1.c71c51d8e78afp-3 0x1.7466496cb03dep-3 0x1.39a09d078c69fp-3 0x1.2f112df3e5244p-3""".split()
]
P = [0.0] + [
    float.fromhex(h)
    for h in """0x1.555555555553ep-3 -0x1.6c16c16bebd93p-9 0x1.1566aaf25de2cp-14
    -0x1.bbd41c5d26bf1p-20 0x1.6376972bea4d0p-25""".split()
]


def _bits(x: float) -> int:
    return struct.unpack("<q", struct.pack("<d", x))[0]


def _float(bits: int) -> float:
    return struct.unpack("<d", struct.pack("<q", bits))[0]


def log(x: float) -> float:
    """fdlibm's ln for x = 0 or a positive normal double, as common/portable_math.py writes it."""
    if x == 0.0:
        return -math.inf
    bits = _bits(x)
    high = bits >> 32
    k = (high >> 20) - 1023
    high &= 0x000FFFFF
    i = (high + 0x95F64) & 0x100000
    f = _float(((high | (i ^ 0x3FF00000)) << 32) | (bits & 0xFFFFFFFF)) - 1.0
    k += i >> 20
    hfsq = 0.5 * f * f
    s = f / (2.0 + f)
    z = s * s
    w = z * z
    r = z * (LG[1] + w * (LG[3] + w * (LG[5] + w * LG[7]))) + w * (LG[2] + w * (LG[4] + w * LG[6]))
    return k * LN2_HI - ((hfsq - (s * (hfsq + r) + k * LN2_LO)) - f)


def exp(t: float) -> float:
    """fdlibm's e^t for t <= 0 (below -800 as -800), as common/portable_math.py writes it."""
    t = max(t, -800.0)
    kf = (t * INVERSE_LN2 + 6755399441055744.0) - 6755399441055744.0
    hi = t - kf * LN2_HI
    lo = kf * LN2_LO
    r = hi - lo
    rr = r * r
    c = r - rr * (P[1] + rr * (P[2] + rr * (P[3] + rr * (P[4] + rr * P[5]))))
    y = 1.0 - ((lo - (r * c) / (2.0 - c)) - hi)
    return (y * _float((int(kf) + 2023) << 52)) * 2.0**-1000


class Draws:
    """Raw draws first, first + 1, ... of one stream (a component's own)."""

    def __init__(self, seed: int, first: int) -> None:
        self.seed = int(seed)
        self.counter = first

    def raw(self) -> int:
        z = (self.seed + (self.counter + 1) * GOLDEN_GAMMA) & MASK
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK
        self.counter += 1
        return z ^ (z >> 31)

    def uniform(self) -> float:
        return (self.raw() >> 11) * 2.0**-53

    def normal(self) -> float:
        """The 256-layer ziggurat."""
        while True:
            z = self.raw()
            layer, j, negative = z & 255, z >> 12, (z >> 8) & 1
            x = -(j * WIDTH[layer]) if negative else j * WIDTH[layer]
            if j < INNER[layer]:
                return x
            if layer == 0:
                while True:
                    a = -log(1.0 - self.uniform()) / TAIL
                    b = -log(1.0 - self.uniform())
                    if b + b > a * a:
                        return -(TAIL + a) if negative else TAIL + a
            low = HEIGHT[layer]
            if low + self.uniform() * (HEIGHT[layer + 1] - low) < exp(-0.5 * (x * x)):
                return x


def squeeze(d: float, t: float) -> float:
    """1 + 3 d L(t)."""
    if t < -0.75:
        return -math.inf
    tail = 1.0 / 6.0 if t >= 0.0 else (1.0 / 3.0 if t >= -0.5 else 2.0 / 3.0)
    return 1.0 + (3.0 * d) * ((t * t) * (t * t) * (-0.25 + t * (0.2 - t * tail)))


def gamma(draws: Draws, shape: float) -> tuple[float, float]:
    """Marsaglia-Tsang Gamma(shape >= 1) with the new squeeze; returns (variate, w)."""
    d = shape - 1.0 / 3.0
    c = 1.0 / math.sqrt(9.0 * d)
    while True:
        while True:
            x = draws.normal()
            t = c * x
            v = 1.0 + t
            if v > 0.0:
                break
        s = squeeze(d, t)
        v = v * v * v
        u = draws.uniform()
        if u < s:
            return d * v, (s - u) / s
        if log(u) < 0.5 * (x * x) + d * (1.0 - v + log(v)):
            return d * v, 1.0 - draws.uniform()


def dirichlet_row(seed: int, first_component: int, alpha: list[float]) -> list[float]:
    """One draw of Dir(alpha); component k uses its own draws (first_component + k) << 32, ...

    Gamma(a) = Gamma(a + 1) U^(1/a) for a < 1, U^(1/a) = w^(1/a) in log space.
    """
    g = []
    exponents = []
    for k, a in enumerate(alpha):
        draws = Draws(seed, (first_component + k) << 32)
        if a < 1.0:
            variate, w = gamma(draws, a + 1.0)
            exponents.append(log(w) * (1.0 / a))
        else:
            variate, _ = gamma(draws, a)
            exponents.append(0.0)
        g.append(variate)
    if any(a < 1.0 for a in alpha):
        largest = max(exponents)
        g = [
            gk * exp(e - largest) if a < 1.0 else gk
            for gk, e, a in zip(g, exponents, alpha, strict=True)
        ]
    total = 0.0
    for gk in g:
        total += gk
    scale = 1.0 / total
    return [gk * scale for gk in g]


def sample_dirichlet(alpha: np.ndarray, count: int, seed: int) -> np.ndarray:
    """float64[count, O, K]: component (n O + o) K + k owns the draws from its index << 32."""
    rows = [[float(a) for a in row] for row in np.asarray(alpha, dtype=np.float64)]
    n_obs, n_actions = len(rows), len(rows[0])
    out = [
        [dirichlet_row(int(seed), (n * n_obs + o) * n_actions, rows[o]) for o in range(n_obs)]
        for n in range(count)
    ]
    return np.array(out, dtype=np.float64).reshape(count, n_obs, n_actions)


# -- the fit -----------------------------------------------------------------------------------


def log_dirichlet_pdf(p: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """ln Dir(p | alpha) for p float64[..., K] (with ln(p + TINY) as the CEM takes it)."""
    return (
        gammaln(alpha.sum())
        - gammaln(alpha).sum()
        + ((alpha - 1.0) * np.log(p + TINY)).sum(axis=-1)
    )


def dirichlet_kl(beta: np.ndarray, alpha: np.ndarray) -> float:
    """KL(Dir(beta) || Dir(alpha)), the standard closed form."""
    b = beta.sum()
    return float(
        gammaln(b)
        - gammaln(beta).sum()
        - gammaln(alpha.sum())
        + gammaln(alpha).sum()
        + ((beta - alpha) * (digamma(beta) - digamma(b))).sum()
    )


def objective(
    alpha: np.ndarray, elites: np.ndarray, alpha_old: np.ndarray, smoothing: float = SMOOTHING
) -> float:
    """method §2: H(elites, Dir(alpha)) + s KL(Dir(alpha_old) || Dir(alpha)); elites
    float64[E, K]."""
    cross_entropy = -float(np.mean(log_dirichlet_pdf(elites, alpha)))
    return cross_entropy + smoothing * dirichlet_kl(alpha_old, alpha)


def stationarity_target(
    alpha_old: np.ndarray, mean_log: np.ndarray, smoothing: float = SMOOTHING
) -> np.ndarray:
    """t_k = [m_k + s (psi(alpha_old_k) - psi(A_old))] / (1 + s), over the last axis."""
    old_gap = digamma(alpha_old) - digamma(alpha_old.sum(axis=-1, keepdims=True))
    return (mean_log + smoothing * old_gap) / (1.0 + smoothing)


def residual(alpha: np.ndarray, target: np.ndarray) -> np.ndarray:
    """psi(alpha_k) - psi(A) - t_k, over the last axis."""
    return digamma(alpha) - digamma(alpha.sum(axis=-1, keepdims=True)) - target


def reduced_objective(alpha: np.ndarray, target: np.ndarray) -> float:
    """L = sum ln Gamma(alpha_k) - ln Gamma(A) - sum alpha_k t_k: the objective of method §2.2
    divided by 1 + s, up to a constant (its gradient is the residual)."""
    return float(gammaln(alpha).sum() - gammaln(alpha.sum()) - alpha @ target)


def solve_one(alpha_old: np.ndarray, mean_log: np.ndarray, smoothing: float) -> np.ndarray:
    """Newton with the dense Hessian diag(psi'(alpha)) - psi'(A) 1 1^T and np.linalg.solve,
    halving the step until alpha > 0 and L does not increase (L is convex, so this converges);
    once the residual is below 1e-4 (where Newton converges quadratically, and soon L changes by
    less than its rounding), full steps while the residual still shrinks."""
    target = stationarity_target(alpha_old, mean_log, smoothing)
    alpha = alpha_old.copy()
    for _ in range(500):
        r = residual(alpha, target)
        largest = np.abs(r).max()
        if largest < 1e-15:
            break
        hessian = np.diag(polygamma(1, alpha)) - polygamma(1, alpha.sum())
        step = np.linalg.solve(hessian, r)
        if largest < 1e-4:
            trial = alpha - step
            if not (np.all(trial > 0) and np.abs(residual(trial, target)).max() < largest):
                break
            alpha = trial
            continue
        scale = 1.0
        while True:
            trial = alpha - scale * step
            if np.all(trial > 0) and reduced_objective(trial, target) <= reduced_objective(
                alpha, target
            ):
                break
            scale *= 0.5
            if scale < 1e-30:
                raise ArithmeticError("reference Newton cannot decrease the objective")
        alpha = trial
    return alpha


def solve(alpha_old: np.ndarray, mean_log: np.ndarray, smoothing: float = SMOOTHING) -> np.ndarray:
    """alpha solving the stationarity condition, row by row: float64[R, K]."""
    alpha_old = np.asarray(alpha_old, dtype=np.float64)
    mean_log = np.asarray(mean_log, dtype=np.float64)
    return np.stack([solve_one(a, m, smoothing) for a, m in zip(alpha_old, mean_log, strict=True)])


# -- the update --------------------------------------------------------------------------------


def elite_members(fitness: np.ndarray, order: np.ndarray) -> np.ndarray:
    """Members of the teams sorted by fitness (float64[50]), best first, ties by team order."""
    return order[np.argsort(-fitness, kind="stable")]


def mean_log(policies: np.ndarray, members: np.ndarray) -> np.ndarray:
    """float64[O, K]: mean over members of ln(p + TINY)."""
    return np.log(policies[members] + TINY).mean(axis=0)


def update_population(
    alpha: np.ndarray, policies: np.ndarray, fitness: np.ndarray, order: np.ndarray, seed: int,
    cem: CemParameters = DEFAULT_CEM,
) -> tuple[np.ndarray, np.ndarray]:
    """One population: alpha float64[O, K], policies float64[N, O, K], fitness float64[N]
    (by team), order int64[N], N = cem.population (50). Returns (new alpha, new policies):
    the best cem.elites (25) fitted with s = cem.kl_weight (10), the best survivors (13) kept,
    then cem.reinserted (37) fresh draws."""
    members = elite_members(fitness, order)
    alpha_new = solve(alpha, mean_log(policies, members[: cem.elites]), cem.kl_weight)
    fresh = sample_dirichlet(alpha_new, cem.reinserted, seed)
    return alpha_new, np.concatenate([policies[members[: cem.survivors]], fresh])


def initial_populations(
    seeds: np.ndarray, n_actions: int, n_obs: int = 80, cem: CemParameters = DEFAULT_CEM
) -> tuple[np.ndarray, np.ndarray]:
    """alpha = cem.initial_alpha (1) and cem.population (50) Dir(alpha) members per population.

    Returns (float64[R, O, K], float64[R, N, O, K]) for R = len(seeds).
    """
    alpha = np.full((len(seeds), n_obs, n_actions), float(cem.initial_alpha))
    policies = np.stack(
        [sample_dirichlet(alpha[i], cem.population, int(s)) for i, s in enumerate(seeds)]
    )
    return alpha, policies
