"""Portable, branch-free arithmetic for the kernels: the same doubles on every machine.

- :func:`select` and :func:`trailing_zeros`, for the rollout kernel (below);
- :func:`log` and :func:`exp` (t <= 0), for the Dirichlet sampler (science/dirichlet_sampling);
- :func:`exp_nonpositive` and its vectorised twin, for the ensemble critics' lazy decay.

The two exps are different methods on purpose, and each fixes its callers' numbers: ``exp`` is
fdlibm's (1 ulp, t < -800 counts as -800), ``exp_nonpositive`` a degree-13 Taylor series
(within 1 ulp, exactly 1 at 0, flushed to 0 below -708.39). Replacing one by the other would
change every result of the runs that use it.

:func:`log` and :func:`exp` are fdlibm's methods and coefficients (e_log.c, e_exp.c; Sun
Microsystems, freely distributable), branch-free so that loops over them vectorise, within
1 ulp. Built from + - * / and bit operations only, they give the same doubles on every machine
and in plain Python (tests/references/cem.py), which libm does not promise. ``log`` takes 0
(-inf) and positive normal doubles, ``exp`` takes t <= 0 (t < -800 counts as -800, giving 0).

**select and trailing_zeros.**

numba lowers ``a if c else b`` to control flow, and LLVM keeps many of those as conditional
jumps. In the rover domain most such conditions are coin flips (which rover is nearer, whether
a running sum has passed a random threshold), so each is a likely branch mispredict, which
costs more than the arithmetic around it. These intrinsics emit LLVM's ``select`` and
``llvm.cttz`` directly, which become ``cmov``/``tzcnt``. They change no value: ``select(c, a,
b)`` is exactly ``a if c else b``.

Measured (bench/README.md, "Branch-free sampling"): the categorical sampler written with them
made the rollout kernel about 1.3x faster, with the same trajectories bit for bit.
"""

from __future__ import annotations

import math

import llvmlite.ir as llvm_ir
import numba
import numpy as np
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic


@intrinsic
def select(typing_context, condition, if_true, if_false):  # noqa: ANN001, ANN201 (intrinsic)
    """``if_true if condition else if_false`` as one LLVM select; both operands are evaluated.

    condition: a bool; if_true and if_false: the same numba type (int64 with int64, float64
    with float64: mixed types are refused at compile time rather than silently converted).
    """
    if not isinstance(condition, types.Boolean) or if_true != if_false:
        return None
    signature = if_true(condition, if_true, if_false)

    def codegen(context, builder, signature, arguments):  # noqa: ANN001, ANN202
        chosen, first, second = arguments
        return builder.select(chosen, first, second)

    return signature, codegen


@intrinsic
def trailing_zeros(typing_context, value):  # noqa: ANN001, ANN201 (intrinsic)
    """The index of the lowest set bit of a nonzero integer (``llvm.cttz``).

    For 0 the result is the integer's width (cttz with is_zero_poison = false).
    """
    if not isinstance(value, types.Integer):
        return None
    signature = value(value)

    def codegen(context, builder, signature, arguments):  # noqa: ANN001, ANN202
        (argument,) = arguments
        width = argument.type.width
        function_type = llvm_ir.FunctionType(argument.type, [argument.type, llvm_ir.IntType(1)])
        function = cgutils.get_or_insert_function(
            builder.module, function_type, f"llvm.cttz.i{width}"
        )
        return builder.call(function, [argument, llvm_ir.Constant(llvm_ir.IntType(1), 0)])

    return signature, codegen


# -- portable log and exp (fdlibm) ---------------------------------------------------------

# fdlibm's constants (the hex is the exact double).
LN2_HI = float.fromhex("0x1.62e42fee00000p-1")
LN2_LO = float.fromhex("0x1.a39ef35793c76p-33")
INVERSE_LN2 = float.fromhex("0x1.71547652b82fep+0")
LOG_COEFFICIENTS = tuple(
    float.fromhex(h)
    for h in (
        "0x1.5555555555593p-1",
        "0x1.999999997fa04p-2",
        "0x1.2492494229359p-2",
        "0x1.c71c51d8e78afp-3",
        "0x1.7466496cb03dep-3",
        "0x1.39a09d078c69fp-3",
        "0x1.2f112df3e5244p-3",
    )
)
EXP_COEFFICIENTS = tuple(
    float.fromhex(h)
    for h in (
        "0x1.555555555553ep-3",
        "-0x1.6c16c16bebd93p-9",
        "0x1.1566aaf25de2cp-14",
        "-0x1.bbd41c5d26bf1p-20",
        "0x1.6376972bea4d0p-25",
    )
)
_LG1, _LG2, _LG3, _LG4, _LG5, _LG6, _LG7 = LOG_COEFFICIENTS
_P1, _P2, _P3, _P4, _P5 = EXP_COEFFICIENTS
#: 1.5 * 2**52: adding and subtracting it rounds a double below 2**51 to an integer (nearest-even).
ROUNDER = 6755399441055744.0
EXP_FLOOR = -800.0
TWO_TO_MINUS_1000 = 2.0**-1000


# -- portable log and exp --------------------------------------------------------------------------


@intrinsic
def _float_bits(typingctx, x):  # noqa: ANN001, ANN202 (numba intrinsic signature)
    """The IEEE bits of a float64 as an int64."""
    if x != types.float64:
        return None

    def codegen(context, builder, signature, args):  # noqa: ANN001, ANN202
        return builder.bitcast(args[0], llvm_ir.IntType(64))

    return types.int64(types.float64), codegen


@intrinsic
def _bits_float(typingctx, bits):  # noqa: ANN001, ANN202 (numba intrinsic signature)
    """The float64 whose IEEE bits are the int64 ``bits``."""
    if bits != types.int64:
        return None

    def codegen(context, builder, signature, args):  # noqa: ANN001, ANN202
        return builder.bitcast(args[0], llvm_ir.DoubleType())

    return types.float64(types.int64), codegen


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def log(x: float) -> float:
    """ln x for x = 0 (-inf) or a positive normal double (fdlibm's method, branch-free)."""
    bits = _float_bits(x)
    high = bits >> 32
    k = (high >> 20) - 1023
    high &= 0x000FFFFF
    # Scale the mantissa into [sqrt(2)/2, sqrt(2)).
    i = (high + 0x95F64) & 0x100000
    y = _bits_float(((high | (i ^ 0x3FF00000)) << 32) | (bits & 0xFFFFFFFF))
    k += i >> 20
    f = y - 1.0
    hfsq = 0.5 * f * f
    s = f / (2.0 + f)
    dk = float(k)
    z = s * s
    w = z * z
    t1 = w * (_LG2 + w * (_LG4 + w * _LG6))
    t2 = z * (_LG1 + w * (_LG3 + w * (_LG5 + w * _LG7)))
    r = t2 + t1
    result = dk * LN2_HI - ((hfsq - (s * (hfsq + r) + dk * LN2_LO)) - f)
    return result if x > 0.0 else -np.inf


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def exp(t: float) -> float:
    """e^t for t <= 0 (fdlibm's method, branch-free); t below EXP_FLOOR counts as EXP_FLOOR."""
    t = max(t, EXP_FLOOR)
    kf = (t * INVERSE_LN2 + ROUNDER) - ROUNDER
    hi = t - kf * LN2_HI
    lo = kf * LN2_LO
    r = hi - lo
    rr = r * r
    c = r - rr * (_P1 + rr * (_P2 + rr * (_P3 + rr * (_P4 + rr * _P5))))
    y = 1.0 - ((lo - (r * c) / (2.0 - c)) - hi)
    # y 2^k as (y 2^(k + 1000)) 2^-1000: the first product is exact, the second rounds once.
    scale = _bits_float((np.int64(kf) + 2023) << 52)
    return (y * scale) * TWO_TO_MINUS_1000


# -- exp for x <= 0, Taylor (the ensemble critics' decay) -------------------------------------

_LOG2E = 1.4426950408889634
# fdlibm's split of ln 2: k * _LN2_HI is exact for |k| < 2**20, so r below is accurate.
_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10
# Below this, exp(x) < 2**-1022 would be subnormal: flushed to 0 (an error < 2.3e-308).
_UNDERFLOW = -708.39
# Taylor coefficients 1/n!, n = 0..13; the remainder r**14 / 14! < 5e-18 for |r| <= ln(2)/2.
_C0, _C1, _C2, _C3, _C4, _C5, _C6, _C7, _C8, _C9, _C10, _C11, _C12, _C13 = (
    1.0 / math.factorial(n) for n in range(14)
)


@numba.njit(cache=True, inline="always")
def _exp_reduced(x: float) -> tuple[float, float]:
    """(p, k) with exp(x) = p * 2**k, |log p| <= ln(2)/2, for x clamped to >= _UNDERFLOW."""
    x = max(x, _UNDERFLOW)
    k = np.floor(x * _LOG2E + 0.5)
    r = (x - k * _LN2_HI) - k * _LN2_LO
    p = _C13
    p = p * r + _C12
    p = p * r + _C11
    p = p * r + _C10
    p = p * r + _C9
    p = p * r + _C8
    p = p * r + _C7
    p = p * r + _C6
    p = p * r + _C5
    p = p * r + _C4
    p = p * r + _C3
    p = p * r + _C2
    p = p * r + _C1
    p = p * r + _C0
    return p, k


@numba.njit(cache=True, inline="always")
def exp_nonpositive(x: float) -> float:
    """exp(x) for x <= 0 (x > 0 unsupported): within 1 ulp, exactly 1 at 0, 0 below -708.39.

    Bit for bit equal to :func:`exp_nonpositive_into`.
    """
    if x < _UNDERFLOW:
        return 0.0
    p, k = _exp_reduced(x)
    return math.ldexp(p, np.int64(k))


@numba.njit(cache=True, inline="always")
def exp_nonpositive_into(values: np.ndarray, bits: np.ndarray) -> None:
    """values[i] <- exp_nonpositive(values[i]), vectorised; bits: int64[>= n] scratch.

    2**k is assembled in its IEEE bit pattern (exponent k + 1023), exact for the normal
    range that _UNDERFLOW leaves, so p * 2**k equals ldexp(p, k).
    """
    steps = values.shape[0]
    for t in range(steps):
        flushed = values[t] < _UNDERFLOW
        p, k = _exp_reduced(values[t])
        values[t] = 0.0 if flushed else p
        bits[t] = (np.int64(k) + 1023) << 52
    scales = bits.view(np.float64)
    for t in range(steps):
        values[t] *= scales[t]
