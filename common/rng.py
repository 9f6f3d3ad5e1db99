"""Counter-based random streams shared by the rollout and the CEM.

A stream is SplitMix64: draw n (0-based) of a stream with 64-bit seed s is
``mix64(s + (n + 1) * GOLDEN_GAMMA)`` (all arithmetic modulo 2**64), and a uniform double in
[0, 1) is its top 53 bits times 2**-53. Because draw n is a pure function of (s, n), a slow
reference in tests/ reproduces any kernel's numbers exactly, and a batch can carry a seed
instead of random state (docs/design.md §3.2).

Seeds for streams come from ``numpy.random.SeedSequence`` keyed by (root seed, purpose,
generation): see :func:`stream_seeds`. Nothing here reads a global RNG.
"""

from __future__ import annotations

import numba
import numpy as np

GOLDEN_GAMMA = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
_TO_UNIT = 1.0 / 9007199254740992.0  # 2**-53

# Purposes of derived seeds; part of the determinism contract, never renumber.
PURPOSE_INITIAL_POPULATION = 0
PURPOSE_SHUFFLE = 1
PURPOSE_EPISODES = 2
PURPOSE_CEM_SAMPLING = 3
PURPOSE_LOGGING_TEAM = 4
PURPOSE_EVALUATION = 5
PURPOSE_EVALUATION_POLICIES = 6


@numba.njit(cache=True, inline="always")
def mix64(z: np.uint64) -> np.uint64:
    """SplitMix64's output function (Steele, Lea and Flood 2014)."""
    z = (z ^ (z >> np.uint64(30))) * _MIX1
    z = (z ^ (z >> np.uint64(27))) * _MIX2
    return z ^ (z >> np.uint64(31))


@numba.njit(cache=True, inline="always")
def draw64(seed: np.uint64, index: np.uint64) -> np.uint64:
    """Raw 64-bit draw ``index`` (0-based) of stream ``seed``: the one SplitMix64 draw."""
    return mix64(seed + (index + np.uint64(1)) * GOLDEN_GAMMA)


@numba.njit(cache=True, inline="always")
def uniform(seed: np.uint64, index: np.uint64) -> float:
    """Draw ``index`` of stream ``seed`` as a double in [0, 1)."""
    return float(draw64(seed, index) >> np.uint64(11)) * _TO_UNIT


def uniform_reference(seed: int, index: int) -> float:
    """Pure-Python twin of :func:`uniform`, for references and tests."""
    mask = (1 << 64) - 1
    z = (seed + (index + 1) * 0x9E3779B97F4A7C15) & mask
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & mask
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & mask
    z = z ^ (z >> 31)
    return (z >> 11) * 2.0**-53


def stream_seeds(root_seed: int, purpose: int, generation: int, count: int) -> np.ndarray:
    """``count`` independent 64-bit stream seeds for (root seed, purpose, generation).

    Returns uint64[count]. ``generation`` is -1 for things drawn before generation 0.
    """
    sequence = np.random.SeedSequence(entropy=root_seed, spawn_key=(purpose, generation + 1))
    return sequence.generate_state(count, dtype=np.uint64)


def generator(root_seed: int, purpose: int, generation: int) -> np.random.Generator:
    """A numpy Generator for (root seed, purpose, generation), for cheap coordinator draws."""
    sequence = np.random.SeedSequence(entropy=root_seed, spawn_key=(purpose, generation + 1))
    return np.random.Generator(np.random.PCG64(sequence))
