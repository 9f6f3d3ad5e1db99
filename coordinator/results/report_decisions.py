"""The page's part on a study that decided its seeds (docs/method.md §9): each comparison's
decision, seeds and anytime-valid interval, and its rounds, from the rows study_table.py
makes for ``bfc-results table`` (one computation for both). Empty for a database that holds
no study, so a live page shows it as soon as a study's first round is stored.
"""

from __future__ import annotations

from html import escape
from typing import Any

from bfc.coordinator.results.decisions import StudyDesignError
from bfc.coordinator.results.sequences import ASSUMPTIONS
from bfc.coordinator.results.study_table import (
    INTERVAL,
    decision_cell,
    decision_rows,
    describe_design,
    interval_text,
    rounds_text,
    stored_design,
)


def study_of(reader, where: dict[str, Any] | None) -> dict[str, Any]:
    """The page's ``"decisions"``: the design's words and the comparisons ({} if none)."""
    design = stored_design(reader)
    if design is None:
        return {}
    try:
        rows = decision_rows(reader, design, where)
    except StudyDesignError:
        return {}
    return {"design": describe_design(design, True), "comparisons": rows}


def decisions_fragment(page: dict[str, Any]) -> str:
    study = page.get("decisions") or {}
    if not study.get("comparisons"):
        return ""
    rows = []
    for row in study["comparisons"]:
        point = row["points"][-1] if row["points"] else None
        mean = "-" if point is None or point["mean"] is None else f"{point['mean']:+.2f}"
        rows.append(
            f"<tr data-state={escape(row['state'])}><td class=l><code>{escape(row['arm'])}"
            f"</code></td><td>{escape(decision_cell(row))}</td><td class=l><code>"
            f"{escape(row['baseline'])}</code></td><td>{row['seeds']}</td><td>{mean}</td>"
            f"<td>{escape(interval_text(point))}</td><td class=l>"
            f"{escape(rounds_text(row))}</td></tr>")
    decided = sum(1 for row in study["comparisons"] if row["state"] != "undecided")
    return (f"<h2>Study decisions: {decided} of {len(study['comparisons'])} comparisons "
            f"decided</h2><p>{escape(study['design'])}</p>"
            "<div class=scroll><table id=decisions><tr><th class=l>arm</th><th></th>"
            "<th class=l>baseline</th><th>seeds</th><th>difference</th>"
            f"<th>{escape(INTERVAL)}</th><th class=l>by round (seeds, interval)</th></tr>"
            + "".join(rows) + f"</table></div><p class=muted>{escape(ASSUMPTIONS)}</p>")
