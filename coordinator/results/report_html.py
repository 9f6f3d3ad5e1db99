"""The report as one self-contained HTML page: inline CSS, inline SVG, inline JavaScript.

Nothing is fetched from the network. The page is made of fragments (:func:`fragments`: the
table, the learning curves with their toggles, the variant sections, the comparisons, the
provenance), each in a ``<div id=fragment-NAME>``, and carries its data as JSON
(page_data.py) in ``<script id=page-data type=application/json>``.

The same page is served live by serve.py (``live=True``): a progress panel whose script polls
``progress.json`` and, when the data changed, fetches ``data.json`` and replaces the fragments
in place (report.js), keeping the user's toggles, opened sections and scroll position.

The page names its database by file name only, and says nothing of the machine that made it:
the code versions and machines it shows are the ones stored with the runs' experiments.
"""

from __future__ import annotations

import json
from html import escape
from importlib import resources
from typing import Any

from bfc.coordinator.results import page_data
from bfc.coordinator.results.statistics import (
    INTERVAL_NAME,
    INTERVAL_TEXT,
    OVERLAP_NAME,
    format_p,
)
from bfc.coordinator.results.table import format_interval, paper_cells
from bfc.coordinator.results.values import number

_CSS = """
body{font-family:system-ui,sans-serif;margin:0 24px 40px;color:#222;max-width:1240px}
h1{font-size:22px}h2{font-size:18px;margin-top:32px;border-bottom:1px solid #ddd}
h3{font-size:15px}table{border-collapse:collapse;font-size:13px;margin:8px 0}
td,th{border:1px solid #ddd;padding:3px 8px;text-align:right}th{background:#f4f4f4}
td.l,th.l{text-align:left}.no{color:#b00;font-weight:bold}.muted{color:#777}
code,pre{font-size:12px;background:#f6f6f6}pre{padding:8px;white-space:pre-wrap}
.toggles label{margin-right:14px;font-size:13px;white-space:nowrap}
.swatch{display:inline-block;width:12px;height:12px;margin-right:4px;vertical-align:middle}
.charts{display:flex;flex-wrap:wrap;gap:8px}.hidden{display:none}
svg.chart{max-width:100%;height:auto}.scroll{overflow-x:auto}
details{margin:10px 0}summary{cursor:pointer;font-weight:bold}
.replay{display:inline-block;width:350px;margin:8px 18px 8px 0;vertical-align:top;font-size:13px}
.replay button{margin-right:6px}#live{background:#fffbe6;padding:6px 12px;border:1px solid #eed}
#waiting{font-size:16px;font-weight:bold}#data-age{font-style:italic}
"""

_SCRIPT_NAME = "report.js"
#: serve.py replaces this with the progress JSON of the moment of each request
LIVE_PLACEHOLDER = "/*live-progress*/null"
#: the parts of the page that change with the data, in page order
FRAGMENTS = ("table", "curves", "variants", "comparisons", "provenance")
#: how the page words its intervals (the statistics module's names replace these at merge)
TABLE_INTERVAL = INTERVAL_TEXT
OVERLAP_INTERVAL = f"our mean {OVERLAP_NAME}, used only for the overlap check"


def _script() -> str:
    return resources.files("bfc.coordinator.results").joinpath(_SCRIPT_NAME).read_text()


def _runs(count: int) -> str:
    return f"{count} run" if count == 1 else f"{count} runs"


def table_heading(page: dict[str, Any]) -> str:
    """"Table 1: converged scores" only when a row is the paper's configuration."""
    if any(row.get("paper_configuration") for row in page["table"]):
        return "Table 1: converged scores"
    return "Converged scores"


def table_fragment(page: dict[str, Any]) -> str:
    """The converged-score table: the columns of ``bfc-results table``."""
    head = ("<tr><th class=l>variant</th><th class=l>paper row</th><th class=l>sensing</th>"
            f"<th>generations</th><th>runs</th><th>converged (± {INTERVAL_NAME})</th>"
            f"<th>final evaluation (± {INTERVAL_NAME})</th><th>paper (± 1.96 SE)</th>"
            "<th>overlap (ours ± 1.96 SE)</th></tr>")
    body = []
    for row in page["table"]:
        paper, overlap = paper_cells(row)
        if row["agrees_with_paper"] is False:
            overlap = f"<span class=no>{escape(overlap)}</span>"
        else:
            overlap = escape(overlap)
        body.append(
            f"<tr data-variant=\"{escape(row['variant'])}\" data-label=\"{escape(row['label'])}"
            f"\"><td class=l><code>{escape(row['label'])}</code></td><td class=l>"
            f"{escape(row['paper_row'] or '-')}</td><td class=l>{escape(row['sensing'])}</td>"
            f"<td>{row['generations']}</td><td>{row['runs']}</td>"
            f"<td class=converged>"
            f"{format_interval(row['converged_mean'], row['converged_ci95'])}</td>"
            f"<td>{format_interval(row['evaluation_mean'], row['evaluation_ci95'])}</td>"
            f"<td>{escape(paper)}</td><td>{overlap}</td></tr>")
    if not body:
        return "<p class=muted id=results-table-empty>No runs to show yet.</p>"
    return f"<div class=scroll><table id=results-table>{head}{''.join(body)}</table></div>"


def _toggles(page: dict[str, Any]) -> str:
    boxes = [f'<label><input type=checkbox checked data-key="{escape(v["key"])}">'
             f'<span class=swatch style="background:{v["colour"]}"></span>'
             f'{escape(v["key"])}</label>' for v in page["variants"]]
    return ('<div class=toggles id=toggles>' + "".join(boxes) +
            ' <button id=all-on>all</button> <button id=all-off>none</button></div>')


def curves_fragment(page: dict[str, Any]) -> str:
    """The toggles (one checkbox per arm) and the learning-curves chart."""
    if not page["variants"]:
        return "<p class=muted>No curves yet.</p>"
    return f"{_toggles(page)}\n{page['curves_chart']}"


def _variant(entry: dict[str, Any], expanded: bool = False) -> str:
    rows = []
    for run in entry["runs"]:
        score = run["converged_score"]
        evaluation = run["evaluation"]
        # "-" before a running run has 250 generations (statistics.has_converged_window)
        shown = run.get("converged_ready", True) and run["generations"]
        rows.append(
            f"<tr><td>{run['run_id']}</td><td>{run['seed']}</td><td class=l>"
            f"{escape(run['status'])}</td><td>{run['generations']}/"
            f"{run['generations_planned']}</td>"
            f"<td>{number(score, 3) if shown else '-'}</td>"
            f"<td>{number(evaluation) if run.get('evaluated') else '-'}</td>"
            f"<td>{run['replay_generations']}</td><td>{run['replay_bytes']:,}</td></tr>")
    table = ("<div class=scroll><table><tr><th>run</th><th>seed</th><th class=l>status</th>"
             "<th>generations</th><th>converged</th><th>final evaluation</th>"
             "<th>stored replays</th><th>replay bytes</th></tr>" + "".join(rows) +
             "</table></div>")
    charts = [entry["runs_chart"]]
    if entry["critic_chart"]:
        charts += [entry["critic_chart"], entry["error_chart"]]
    else:
        charts.append("<p class=muted>No critic columns (critic_f, critic_error) in this "
                      "database for this variant: it has no critic, or its rows were rebuilt "
                      "from CSVs that carry only the score.</p>")
    return (f'<details class=variant data-key="{escape(entry["key"])}"'
            f'{" open" if expanded else ""}><summary>'
            f'<span class=swatch style="background:{entry["colour"]}"></span>'
            f'{escape(entry["key"])}: {_runs(len(entry["runs"]))}, seeds '
            f'{", ".join(map(str, entry["seeds"]))}</summary>{table}'
            f'<div class=charts>{"".join(charts)}</div></details>')


def variants_fragment(page: dict[str, Any]) -> str:
    """One folding section per arm (the first one open)."""
    if not page["variants"]:
        return "<p class=muted>No runs yet.</p>"
    return "".join(_variant(entry, index == 0) for index, entry in enumerate(page["variants"]))


def comparisons_fragment(page: dict[str, Any]) -> str:
    """The paired comparisons by seed, with the CLI's p-values."""
    if not page["comparisons"]:
        return "<p class=muted>No pairs: fewer than two variants with common seeds.</p>"
    rows = "".join(
        f"<tr><td class=l><code>{escape(r['label'])}</code></td><td class=l><code>"
        f"{escape(r['baseline_label'])}</code></td><td>{r['pairs']}</td>"
        f"<td>{number(r['mean'])}</td><td>{number(r['baseline_mean'])}</td>"
        f"<td>{format_interval(r['difference_mean'], r['difference_ci95'])}</td>"
        f"<td>{format_p(r.get('paired_t_p'))}</td><td>{format_p(r.get('wilcoxon_p'))}</td>"
        f"<td>{r['higher']} / {r['lower']}</td></tr>" for r in page["comparisons"])
    return ("<div class=scroll><table id=comparisons><tr><th class=l>variant</th>"
            "<th class=l>baseline</th><th>pairs</th><th>mean</th><th>baseline mean</th>"
            f"<th>difference (± {INTERVAL_NAME})</th><th>paired t p</th><th>Wilcoxon p</th>"
            "<th>higher / lower</th></tr>" + rows + "</table></div>")


def _config_lines(config: str) -> str:
    """A stored run config (JSON) as ``key = value`` lines, nested keys joined by dots."""
    try:
        value = json.loads(config)
    except ValueError:
        return config
    lines: list[str] = []

    def walk(prefix: str, item: Any) -> None:
        if isinstance(item, dict) and item:
            for key in sorted(item):
                walk(f"{prefix}.{key}" if prefix else str(key), item[key])
        else:
            lines.append(f"{prefix} = {json.dumps(item)}")

    walk("", value)
    return "\n".join(lines)


def provenance_fragment(page: dict[str, Any]) -> str:
    """The experiments' commands, code versions and machines, as stored with them, and the
    runs' configurations; the database by file name only."""
    parts = []
    for experiment in page["experiments"]:
        parts.append(f"<h3>experiment {escape(experiment['id'])}, "
                     f"{escape(experiment['created_at'])}</h3>"
                     f"<pre>{escape(experiment['command'] or '')}</pre><p>code version "
                     f"<code>{escape(str(experiment['code_version']))}</code>, machine "
                     f"<code>{escape(str(experiment['host']))}</code> (as stored with the "
                     f"experiment)</p>")
    if not parts:
        parts.append("<p class=muted>No experiments recorded in this database.</p>")
    configs = "".join(f"<pre>{escape(_config_lines(config))}</pre>"
                      for config in page["configs"])
    versions = ", ".join(f"<code>{escape(v)}</code>" for v in page["code_versions"])
    name = page_data.page_data(page)["database"]
    return (f"{''.join(parts)}<h3>run configurations (seed and variant aside)</h3>{configs}"
            f"<p>runs' code versions (stored with the runs): {versions or '-'}</p>"
            f"<p class=muted>Page made by bfc-results from <code>{escape(name)}</code>.</p>")


_FRAGMENT_FUNCTIONS = {"table": table_fragment, "curves": curves_fragment,
                       "variants": variants_fragment, "comparisons": comparisons_fragment,
                       "provenance": provenance_fragment}


def fragments(page: dict[str, Any]) -> dict[str, str]:
    """The HTML of each part that changes with the data, by name (:data:`FRAGMENTS`)."""
    return {name: _FRAGMENT_FUNCTIONS[name](page) for name in FRAGMENTS}


def render(page: dict[str, Any], live: bool = False, refresh_seconds: float = 5.0,
           data: dict[str, Any] | None = None, waiting: str | None = None) -> str:
    """The page's HTML text. ``data``: its page data (page_data.page_data) when the caller
    made it already (serve.py, with the fragments' version); ``waiting``: the line a live page
    shows while its database does not exist yet."""
    if data is None:
        data = page_data.page_data(page)
    embedded = page_data.script_text({k: v for k, v in data.items() if k != "fragments"})
    parts = data.get("fragments") or fragments(page)
    name = escape(data["database"])
    replays = page_data.script_text(page_data.replays_by_file_name(page["replays"]))
    config = json.dumps({"live": live, "refresh": refresh_seconds})
    waiting_line = f"<p id=waiting>{escape(waiting)}</p>" if waiting else "<p id=waiting></p>"
    live_panel = ('<section id=live><h2>Live: progress of the sweep</h2>' + waiting_line +
                  '<p id=live-status>waiting for the first poll…</p><p id=data-age></p>'
                  '<div id=live-processes></div><div id=live-runs></div></section>'
                  if live else "")
    replay_note = ("" if page["replays"] else
                   "<p class=muted id=replay-note>No stored logging teams in this database "
                   "(schema version 2 stores one every 100 generations).</p>")

    def part(fragment: str) -> str:
        return f"<div id=fragment-{fragment} class=fragment>{parts[fragment]}</div>"

    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>bfc results: {name}</title>
<style>{_CSS}</style></head>
<body>
<h1>Bootstrapped fitness critics: results of <code>{name}</code></h1>
{live_panel}
<h2>{table_heading(page)}</h2>
<p>Converged score: each run's mean logged score over its last 250 generations, then the
{TABLE_INTERVAL}. Final evaluation: each run's mean G over its final evaluation episodes,
summarised over runs the same way. "Paper" and "overlap": only for runs of the paper's
configuration; the overlap check compares {OVERLAP_INTERVAL}, with the paper's interval.</p>
{part("table")}
<h2>Learning curves</h2>
<p>Mean over runs of the logged score, moving average over {page['window']} generations; the
band is the {TABLE_INTERVAL} at each generation.</p>
{part("curves")}
<h2>Variants: runs, seeds, per-run curves, critic F against G, critic error</h2>
{part("variants")}
<h2>Paired comparisons (by seed, against the best variant)</h2>
{part("comparisons")}
<h2>Replays</h2>
<p>For each variant's best run, of its last 5 stored logging episodes the one with the
highest logged score (ties: the latest), stepped again from its stored team and seed, and
those given with <code>--replay</code>; each title says which episode it is and why. Frame t
shows the state at the start of step t; the caption counts the captures so far and gives the
episode's G at the last step only. The legend under each replay says what is drawn, in the
words of the <code>bfc-results replay</code> GIF.</p>
{replay_note}<div id=replays></div>
<h2>Command, configuration, code version, machine</h2>
{part("provenance")}
<script id=page-data type="application/json">{embedded}</script>
<script id=replay-data type="application/json">{replays}</script>
<script id=page-config type="application/json">{config}</script>
<script id=live-initial type="application/json">{LIVE_PLACEHOLDER if live else "null"}</script>
<script>{_script()}</script>
</body></html>
"""

