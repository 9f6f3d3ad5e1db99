"""The data a report page is made of, as JSON: what ``bfc-results report`` embeds in the page
(``<script id=page-data type=application/json>``) and what ``bfc-results serve`` answers at
``/data.json``, from the page dict that report.gather gathers.

- ``table``: the rows of ``bfc-results table --json`` (table.table_rows, made JSON-safe by
  values.json_safe: NaN and +-inf as null), so a test or a reader can check the numbers a
  page shows against the command's;
- ``curves``: the learning curves the chart draws, one dict per arm (key, label, runs,
  generations, mean, low, high, runs_per_point; report.gather's ``"curves"``; an empty list
  for a page dict that has none);
- ``comparisons``: the paired comparisons by seed (compare.compare_rows' rows);
- ``database``: the database's file name, never its folder (a page names no scratch path);
- ``version``: a digest of everything above and of the fragments, so equal data has equal
  versions and the live page replaces its parts only when one changed;
- ``fragments`` (the live page's JSON only): the HTML of the parts that change, by name
  (report_html.fragments: the table, the learning curves with their toggles, the variant
  sections, the comparisons, the provenance), which the page's script puts in place.

The static page leaves ``fragments`` out of what it embeds: its HTML is those fragments.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from bfc.coordinator.results.values import json_safe

#: the keys of the page data whose change makes a new version (with the fragments)
DATA_KEYS = ("database", "table", "curves", "comparisons", "decisions")


def page_data(page: dict[str, Any], fragments: dict[str, str] | None = None
              ) -> dict[str, Any]:
    """The page's data, JSON-ready (only lists, dicts, str, finite numbers, bool and None);
    with ``fragments`` (name -> HTML) when given."""
    data: dict[str, Any] = {
        "database": Path(str(page["database"])).name,
        "table": json_safe(page["table"]),
        "curves": json_safe(page.get("curves") or []),
        "comparisons": json_safe(page["comparisons"]),
        "decisions": json_safe(page.get("decisions") or {}),
    }
    if fragments is not None:
        data["fragments"] = dict(fragments)
    data["version"] = version(data)
    return data


def version(data: dict[str, Any]) -> str:
    """A digest of the data's content (its table, curves, comparisons and fragments): 16 hex
    digits that change when any of them does."""
    content = {key: data.get(key) for key in (*DATA_KEYS, "fragments")}
    text = json.dumps(content, sort_keys=True, allow_nan=False, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def script_text(data: dict[str, Any]) -> str:
    """``data`` as strict JSON that can stand inside a ``<script>`` element: every ``<`` is
    written ``\\u003c``, so no ``</script>`` (or ``<!--``) can end it early."""
    return json.dumps(data, allow_nan=False).replace("<", "\\u003c")


def replays_by_file_name(replays: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The page's replays (replay.Shown.as_json) with the database they come from named by
    its file name only."""
    return [{**replay, "database": Path(str(replay["database"])).name}
            if replay.get("database") else replay for replay in replays]
