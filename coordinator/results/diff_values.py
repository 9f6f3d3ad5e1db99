"""Bit-for-bit comparison of two runs' values, for ``bfc-results diff``.

Two values are equal only if their bits are: 0.1 + 0.2 and 0.3 differ, and so do 0.0 and -0.0.
NaN and NULL are the same missing value (SQLite stores NaN as NULL). What differs is described
by a :class:`Difference`: the largest absolute difference among the elements that differ, where
it is (named by the array's axes: "team 3, rover 0"), and both values there, printed with
``repr`` (the shortest text that reads back to the same double, so two values that differ in
the last bit print differently).
"""

from __future__ import annotations

import math
import struct
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

#: the deterministic columns of a ``generations`` row (docs/method.md §3.3; train_seconds is
#: timing and is never compared)
ROW_COLUMNS = ("score", "trace_lambda", "mean_fitness", "best_fitness", "mean_return",
               "best_return", "critic_f", "critic_error")
#: the compared columns of an ``evaluations`` row (docs/method.md §5.3)
EVALUATION_COLUMNS = ("episodes", "mean_return", "sd_return")


@dataclass(frozen=True)
class Difference:
    """How one named value of a stage differs between run A and run B."""

    stage: str  #: the stage of the generation (diff_rebuild.STAGES), or "row" / "evaluation"
    what: str  #: the array or column, e.g. "move_fitness"
    a: str  #: run A's value where the difference is largest (repr), or its shape
    b: str  #: run B's value there
    largest: float | None  #: the largest |A - B| (inf where one side is missing or NaN);
    #: None when the two cannot be compared (shapes or types differ)
    where: str  #: the element, by the array's axes ("team 3, rover 0"); "" for a scalar
    count: int  #: how many elements differ
    size: int  #: how many elements there are

    @property
    def comparable(self) -> bool:
        return self.largest is not None

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def missing(value: Any) -> bool:
    """NULL, or a float NaN (which SQLite stores as NULL)."""
    return value is None or (isinstance(value, float) and math.isnan(value))


def same_bits(a: Any, b: Any) -> bool:
    """True if ``a`` and ``b`` are the same value bit for bit (None and NaN count as one)."""
    if missing(a) or missing(b):
        return missing(a) and missing(b)
    if isinstance(a, float) or isinstance(b, float):
        if not isinstance(a, (int, float)) or not isinstance(b, (int, float)):
            return False
        return struct.pack("<d", float(a)) == struct.pack("<d", float(b))
    return a == b


def value_text(value: Any) -> str:
    """A value as the diff prints it: repr precision, ``NULL`` for a missing one."""
    if missing(value):
        return "NULL"
    if isinstance(value, (np.generic,)):
        value = value.item()
    return repr(value)


def absolute_difference(a: Any, b: Any) -> float:
    """|a - b| of two numbers; inf when exactly one is missing or either is not finite and
    they differ."""
    if missing(a) or missing(b):
        return 0.0 if missing(a) and missing(b) else math.inf
    try:
        difference = abs(float(a) - float(b))
    except (TypeError, ValueError):
        return math.inf
    return math.inf if math.isnan(difference) else difference


def compare_scalars(stage: str, what: str, a: Any, b: Any) -> Difference | None:
    """None if ``a`` and ``b`` are the same bits, else their :class:`Difference`."""
    if same_bits(a, b):
        return None
    return Difference(stage, what, value_text(a), value_text(b), absolute_difference(a, b),
                      "", 1, 1)


def _bits(array: np.ndarray) -> np.ndarray:
    """The array's elements as unsigned integers of the same width (floats by their bits): a
    view, not a copy (a view of the same item size needs no contiguous memory)."""
    if array.dtype.kind in "fc":
        return array.view(f"u{array.dtype.itemsize}")
    return array


def shape_text(array: np.ndarray) -> str:
    return f"{array.dtype}{list(array.shape)}"


def compare_arrays(stage: str, what: str, a: np.ndarray, b: np.ndarray,
                   axes: tuple[str, ...]) -> Difference | None:
    """None if the two arrays are equal bit for bit; else where they differ most.

    Arrays of different shapes or types cannot be compared element by element: their
    Difference says so (``largest`` None, A and B their shapes). ``axes`` names the array's
    axes, for ``where``."""
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape or a.dtype != b.dtype:
        return Difference(stage, what, shape_text(a), shape_text(b), None,
                          "shapes or types differ", a.size, max(a.size, b.size))
    differ = _bits(a) != _bits(b)
    if not differ.any():
        return None
    if a.dtype.kind in "fc":  # two NaNs are the same missing value, whatever their bits
        differ &= ~(np.isnan(a) & np.isnan(b))
    count = int(np.count_nonzero(differ))
    if not count:
        return None
    with np.errstate(invalid="ignore", over="ignore"):
        gaps = np.abs(a.astype(np.float64) - b.astype(np.float64))
    gaps = np.where(differ, np.nan_to_num(gaps, nan=math.inf), -1.0)
    index = np.unravel_index(int(np.argmax(gaps)), a.shape)
    names = (axes + tuple(f"axis {axis}" for axis in range(len(axes), a.ndim)))[:a.ndim]
    where = ", ".join(f"{name} {int(position)}"
                      for name, position in zip(names, index, strict=True))
    return Difference(stage, what, value_text(a[index].item()), value_text(b[index].item()),
                      float(gaps[index]), where, count, int(a.size))


def described(difference: Difference) -> str:
    """One line: "move_fitness: 3 of 200 values differ, at most 5.55e-17 (team 3, rover 0)"."""
    if not difference.comparable:
        return (f"{difference.what}: cannot be compared element by element "
                f"({difference.a} against {difference.b})")
    place = f" ({difference.where})" if difference.where else ""
    if difference.size == 1:
        return f"{difference.what}: {difference.a} against {difference.b}{place}"
    return (f"{difference.what}: {difference.count} of {difference.size} values differ, "
            f"at most {difference.largest:.3g}{place}")
