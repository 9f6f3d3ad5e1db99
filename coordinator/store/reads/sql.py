"""SQL fragments every reader shares: which stored values count as numbers.

Stored values a run should never have (NULL, NaN, which SQLite stores as NULL, +-inf, text in a
numeric column) read as missing wherever a mean is taken (:func:`finite`): a converged score,
an evaluation, a curve's point leave them out.
"""

from __future__ import annotations

#: the largest finite double; SQLite has no isfinite(), and stores NaN as NULL
_LARGEST = "1.7976931348623157e308"

#: a generation number that can index a curve (not NULL, text or negative)
GENERATION_OK = "typeof(generation) = 'integer' and generation >= 0"


def finite(column: str) -> str:
    """SQL: ``column`` if it holds a finite number, else NULL (for NULL, +-inf, and text or
    blobs in a numeric column). SQLite's aggregates skip NULLs, so means leave them out."""
    return (f"(case when typeof({column}) in ('integer', 'real') "
            f"and abs({column}) <= {_LARGEST} then {column} end)")


def table_names(db) -> set[str]:
    """The tables of the database (an older schema lacks the later ones)."""
    return {row["name"] for row in db.query(
        "select name from sqlite_master where type = 'table'")}
