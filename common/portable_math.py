"""Branch-free building blocks for the rollout kernel: a real select, and a trailing-zero count.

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

import llvmlite.ir as llvm_ir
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
