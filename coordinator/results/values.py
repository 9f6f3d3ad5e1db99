"""How ``bfc-results`` shows numbers a run should never store: NULL, NaN (stored by SQLite as
NULL), +-inf, and text or blobs in a numeric column.

The readers (store/reads/) already leave such values out of every mean: a converged
score, a final evaluation, a curve's point. What is left here is how to print them: ``n/a`` in
a table cell (where a number cannot be given), ``null`` in JSON (which has no inf or NaN), and
the note that says how many were left out.
"""

from __future__ import annotations

import json
import math
from typing import Any

#: a table cell for a number that is missing or not finite
NOT_AVAILABLE = "n/a"


def is_number(value: Any) -> bool:
    """A finite int or float (not a bool)."""
    return (isinstance(value, (int, float)) and not isinstance(value, bool)
            and math.isfinite(value))


def number(value: Any, digits: int = 2) -> str:
    """``value`` with ``digits`` decimals, or n/a."""
    return f"{value:.{digits}f}" if is_number(value) else NOT_AVAILABLE


def json_safe(value: Any) -> Any:
    """``value`` with every non-finite float as None and bytes as None (JSON has neither)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {key: json_safe(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(item) for item in value]
    if isinstance(value, (bytes, bytearray, memoryview)):
        return None
    return value


def json_text(value: Any) -> str:
    """Strict JSON (no ``Infinity`` or ``NaN``), indented."""
    return json.dumps(json_safe(value), indent=2, allow_nan=False)


def left_out_note(runs: list[dict[str, Any]]) -> str | None:
    """One line on the scores left out of the runs' converged scores, or None if none was."""
    rows = sum(run.get("converged_left_out") or 0 for run in runs)
    if not rows:
        return None
    without = sum(1 for run in runs if run["converged_score"] is None and run["generations"])
    tail = (f"; {without} run(s) have no finite score there ({NOT_AVAILABLE})" if without
            else "")
    return (f"note: {rows} NULL, NaN or infinite score(s) in the runs' last 250 generations "
            f"are left out of their converged scores{tail}")
