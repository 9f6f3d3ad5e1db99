"""The report as one self-contained HTML page: inline CSS, inline SVG, inline JavaScript.

Nothing is fetched from the network. The same page is served live by serve.py, which adds a
progress panel (``live=True``): its script polls ``progress.json`` on the same server and
reloads the page when the database has new rows.
"""

from __future__ import annotations

import json
import platform
import sys
from html import escape
from importlib import resources
from pathlib import Path
from typing import Any

from bfc.coordinator.results.table import format_interval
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
details{margin:10px 0}summary{cursor:pointer;font-weight:bold}
.replay{display:inline-block;width:350px;margin:8px 18px 8px 0;vertical-align:top;font-size:13px}
.replay button{margin-right:6px}#live{background:#fffbe6;padding:6px 12px;border:1px solid #eed}
"""

_SCRIPT_NAME = "report.js"
#: serve.py replaces this with the progress JSON of the moment of each request
LIVE_PLACEHOLDER = "/*live-progress*/null"


def _script() -> str:
    return resources.files("bfc.coordinator.results").joinpath(_SCRIPT_NAME).read_text()


def _table(page: dict[str, Any]) -> str:
    head = ("<tr><th class=l>variant</th><th class=l>paper row</th><th class=l>sensing</th>"
            "<th>runs</th><th>converged score</th><th>final evaluation</th><th>paper</th>"
            "<th>overlap</th></tr>")
    body = []
    for row in page["table"]:
        overlap = {True: "yes", False: "<span class=no>no</span>", None: "-"}[
            row["agrees_with_paper"]]
        body.append(
            f"<tr data-variant=\"{escape(row['variant'])}\"><td class=l><code>"
            f"{escape(row['label'])}</code></td><td class=l>{escape(row['paper_row'] or '-')}"
            f"</td><td class=l>{escape(row['sensing'])}</td><td>{row['runs']}</td>"
            f"<td>{format_interval(row['converged_mean'], row['converged_ci95'])}</td>"
            f"<td>{format_interval(row['evaluation_mean'], row['evaluation_ci95'])}</td>"
            f"<td>{format_interval(row['paper_mean'], row['paper_ci95'])}</td>"
            f"<td>{overlap}</td></tr>")
    return f"<table id=results-table>{head}{''.join(body)}</table>"


def _toggles(page: dict[str, Any]) -> str:
    boxes = [f'<label><input type=checkbox checked data-key="{escape(v["key"])}">'
             f'<span class=swatch style="background:{v["colour"]}"></span>'
             f'{escape(v["key"])}</label>' for v in page["variants"]]
    return ('<div class=toggles id=toggles>' + "".join(boxes) +
            ' <button id=all-on>all</button> <button id=all-off>none</button></div>')


def _variant(entry: dict[str, Any], expanded: bool = False) -> str:
    rows = []
    for run in entry["runs"]:
        score = run["converged_score"]
        evaluation = run["evaluation"]
        rows.append(
            f"<tr><td>{run['run_id']}</td><td>{run['seed']}</td><td class=l>"
            f"{escape(run['status'])}</td><td>{run['generations']}/"
            f"{run['generations_planned']}</td>"
            f"<td>{number(score, 3) if run['generations'] else '-'}</td>"
            f"<td>{number(evaluation) if run.get('evaluated') else '-'}</td>"
            f"<td>{run['replay_generations']}</td><td>{run['replay_bytes']:,}</td></tr>")
    table = ("<table><tr><th>run</th><th>seed</th><th class=l>status</th><th>generations</th>"
             "<th>converged</th><th>final evaluation</th><th>stored replays</th>"
             "<th>replay bytes</th></tr>" + "".join(rows) + "</table>")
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
            f'{escape(entry["key"])}: {len(entry["runs"])} runs, seeds '
            f'{", ".join(map(str, entry["seeds"]))}</summary>{table}'
            f'<div class=charts>{"".join(charts)}</div></details>')


def _comparisons(page: dict[str, Any]) -> str:
    if not page["comparisons"]:
        return "<p class=muted>No pairs: fewer than two variants with common seeds.</p>"
    rows = "".join(
        f"<tr><td class=l><code>{escape(r['label'])}</code></td><td class=l><code>"
        f"{escape(r['baseline_label'])}</code></td><td>{r['pairs']}</td>"
        f"<td>{number(r['mean'])}</td><td>{number(r['baseline_mean'])}</td>"
        f"<td>{format_interval(r['difference_mean'], r['difference_ci95'])}</td>"
        f"<td>{r['higher']} / {r['lower']}</td></tr>" for r in page["comparisons"])
    return ("<table id=comparisons><tr><th class=l>variant</th><th class=l>baseline</th>"
            "<th>pairs</th><th>mean</th><th>baseline mean</th><th>difference ± 95 %</th>"
            "<th>higher / lower</th></tr>" + rows + "</table>")


def _provenance(page: dict[str, Any]) -> str:
    parts = []
    for experiment in page["experiments"]:
        parts.append(f"<h3>experiment {escape(experiment['id'])}, "
                     f"{escape(experiment['created_at'])}</h3>"
                     f"<pre>{escape(experiment['command'] or '')}</pre><p>code version "
                     f"<code>{escape(str(experiment['code_version']))}</code>, machine "
                     f"<code>{escape(str(experiment['host']))}</code></p>")
    if not parts:
        parts.append("<p class=muted>No experiments recorded in this database.</p>")
    configs = "".join(f"<pre>{escape(config)}</pre>" for config in page["configs"])
    versions = ", ".join(f"<code>{escape(v)}</code>" for v in page["code_versions"])
    made = (f"Page made by bfc-results with Python {platform.python_version()} on "
            f"{escape(platform.node())} ({escape(platform.platform())}) from "
            f"<code>{escape(page['database'])}</code>.")
    return (f"{''.join(parts)}<h3>run configurations (seed and variant aside)</h3>{configs}"
            f"<p>runs' code versions: {versions}</p><p class=muted>{made}</p>")


def render(page: dict[str, Any], live: bool = False, refresh_seconds: float = 5.0) -> str:
    """The page's HTML text."""
    replays = json.dumps(page["replays"]).replace("</", "<\\/")
    config = json.dumps({"live": live, "refresh": refresh_seconds})
    live_panel = ('<section id=live><h2>Live: progress of the sweep</h2>'
                  '<p id=live-status>waiting for the first poll…</p>'
                  '<div id=live-processes></div><div id=live-runs></div></section>'
                  if live else "")
    replay_note = ("" if page["replays"] else
                   "<p class=muted>No stored logging teams in this database (schema version 2 "
                   "stores one every 100 generations).</p>")
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<title>bfc results: {escape(Path(page['database']).name)}</title>
<style>{_CSS}</style></head>
<body>
<h1>Bootstrapped fitness critics: results of <code>{escape(Path(page['database']).name)}</code>
</h1>
{live_panel}
<h2>Table 1</h2>
<p>Converged score: mean logged score over each run's last 250 generations, then mean over runs
± 1.96 SE. Final evaluation: mean G of each run's final evaluation episodes, averaged the same
way. "Overlap": the 95 % interval overlaps the paper's.</p>
{_table(page)}
<h2>Learning curves</h2>
{_toggles(page)}
{page['curves_chart']}
<h2>Variants: runs, seeds, per-run curves, critic F against G, critic error</h2>
{''.join(_variant(entry, index == 0) for index, entry in enumerate(page['variants']))}
<h2>Paired comparisons (by seed, against the best variant)</h2>
{_comparisons(page)}
<h2>Replays</h2>
<p>The last stored logging episode of each variant's best run, stepped again from its stored
team and seed, and those given with <code>--replay</code> (their titles say where from).
Green squares: POIs; discs: rovers with their trails; thin lines: each rover's
current target (P = POI, R1-R3 = ranked rovers); stars: captures.</p>
{replay_note}<div id=replays></div>
<h2>Command, configuration, code version, machine</h2>
{_provenance(page)}
<script id=replay-data type="application/json">{replays}</script>
<script id=page-config type="application/json">{config}</script>
<script id=live-initial type="application/json">{LIVE_PLACEHOLDER if live else "null"}</script>
<script>{_script()}</script>
</body></html>
"""


def python_description() -> str:
    return f"Python {sys.version.split()[0]}"
