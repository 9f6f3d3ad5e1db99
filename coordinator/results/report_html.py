"""The report as one self-contained HTML page: inline CSS, inline SVG, inline JavaScript.

Nothing is fetched from the network. The page is made of fragments (:func:`fragments`: the
table, the learning curves with their toggles, the variant sections, the comparisons, the
provenance with each arm's settings), each in a ``<div id=fragment-NAME>``, and carries its
data as JSON (page_data.py) in ``<script id=page-data type=application/json>``. A fragment
holds its own heading and paragraph, worded for the runs it shows (page_words.py: one run has
no band and no interval), so they change with the data on the live page too.

On a narrow screen (a 390-px phone) the page never scrolls sideways: the tables and each chart
scroll in their own boxes, the table keeps its arm labels in view, and a chart keeps a width at
which its words are 7 px or more (tests/results/test_pages_in_chromium.py measures it).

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

from bfc.coordinator.results import page_data, page_words, run_configs
from bfc.coordinator.results.report_decisions import decisions_fragment
from bfc.coordinator.results.statistics import INTERVAL_NAME, format_p
from bfc.coordinator.results.table import format_interval, paper_cells
from bfc.coordinator.results.values import number

_CSS = """
body{font-family:system-ui,sans-serif;margin:0 24px 40px;color:#222;max-width:1240px}
h1{font-size:22px}h2{font-size:18px;margin-top:32px;border-bottom:1px solid #ddd}
h3{font-size:15px}table{border-collapse:collapse;font-size:13px;margin:8px 0}
td,th{border:1px solid #ddd;padding:3px 8px;text-align:right}th{background:#f4f4f4}
td.l,th.l{text-align:left}.no{color:#b00;font-weight:bold}.muted{color:#777}
code,pre{font-size:12px;background:#f6f6f6}pre{padding:8px;white-space:pre-wrap}
.toggles label{display:inline-block;max-width:100%;margin-right:14px;font-size:13px;
overflow-wrap:anywhere}
.swatch{display:inline-block;width:12px;height:12px;margin-right:4px;vertical-align:middle}
.charts{display:flex;flex-wrap:wrap;gap:8px}.hidden{display:none}
.charts>.chart-box{flex:0 1 600px;max-width:640px}.charts>p{flex:1 1 100%}
svg.chart{max-width:100%;height:auto}.scroll{overflow-x:auto}
details{margin:10px 0}summary{cursor:pointer;font-weight:bold}
.replay{display:inline-block;width:350px;max-width:100%;margin:8px 18px 8px 0;vertical-align:top;
font-size:13px}
.replay button{margin-right:6px}#live{background:#fffbe6;padding:6px 12px;border:1px solid #eed}
#waiting{font-size:16px;font-weight:bold}#data-age{font-style:italic}
.configs{display:flex;flex-wrap:wrap;gap:4px 24px}.arm-config{min-width:0;max-width:100%}
.arm-config p{margin:8px 0 2px}.arm-config pre{margin:2px 0;overflow-x:auto}
mark.differs{background:#ffe98a}.among{font-weight:bold}mark.among{font-weight:bold}
.chart-box{max-width:100%;overflow-x:auto}
#results-table td:first-child{position:sticky;left:0;background:#fff}
#results-table th:first-child{position:sticky;left:0}
@media (max-width:760px){#fragment-curves svg.chart{min-width:700px}
.charts svg.chart{min-width:460px}}
"""

_SCRIPT_NAME = "report.js"
#: serve.py replaces this with the progress JSON of the moment of each request
LIVE_PLACEHOLDER = "/*live-progress*/null"
#: the parts of the page that change with the data, in page order
FRAGMENTS = ("table", "curves", "decisions", "variants", "comparisons", "provenance")


def _script() -> str:
    return resources.files("bfc.coordinator.results").joinpath(_SCRIPT_NAME).read_text()


def _runs_drawn(page: dict[str, Any]) -> list[int]:
    """The runs each arm's mean curve is drawn over (page_words' counts for the curves)."""
    return [entry.get("runs_drawn", len(entry["runs"])) for entry in page["variants"]]


def table_fragment(page: dict[str, Any]) -> str:
    """The converged-score table, the columns of ``bfc-results table``, with its heading and
    the paragraph saying what its numbers are (worded for the runs shown: page_words.py)."""
    rows = page["table"]
    intro = (f"<h2 id=table-heading>{escape(page_words.table_heading(rows))}</h2>"
             f"<p id=table-text>{escape(page_words.table_paragraph(rows))}</p>")
    head = ("<tr><th class=l>variant</th><th class=l>paper row</th><th class=l>sensing</th>"
            f"<th>generations</th><th>runs</th>"
            f"<th>{escape(page_words.table_header('converged', rows))}</th>"
            f"<th>{escape(page_words.table_header('final evaluation', rows))}</th>"
            "<th>paper (± 1.96 SE)</th><th>overlap (ours ± 1.96 SE)</th></tr>")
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
        return f"{intro}<p class=muted id=results-table-empty>No runs to show yet.</p>"
    return (f"{intro}<div class=scroll><table id=results-table>{head}{''.join(body)}</table>"
            "</div>")


def _toggles(page: dict[str, Any]) -> str:
    boxes = [f'<label><input type=checkbox checked data-key="{escape(v["key"])}">'
             f'<span class=swatch style="background:{v["colour"]}"></span>'
             f'{escape(v["key"])}</label>' for v in page["variants"]]
    return ('<div class=toggles id=toggles>' + "".join(boxes) +
            ' <button id=all-on>all</button> <button id=all-off>none</button></div>')


def curves_fragment(page: dict[str, Any]) -> str:
    """The heading and paragraph of the learning curves (worded for the runs drawn), the
    toggles (one checkbox per arm) and the chart."""
    counts = _runs_drawn(page)
    window = page.get("window_used") or page["window"]
    intro = (f"<h2 id=curves-heading>{escape(page_words.curves_heading(counts))}</h2>"
             f"<p id=curves-text>{escape(page_words.curves_paragraph(counts, window))}</p>")
    if not page["variants"]:
        return f"{intro}<p class=muted>No curves yet.</p>"
    return f"{intro}{_toggles(page)}\n<div class=chart-box>{page['curves_chart']}</div>"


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
    # each chart scrolls in its own box where the screen is too narrow for its words
    charts = [f"<div class=chart-box>{chart}</div>" for chart in
              (entry["runs_chart"], entry["critic_chart"], entry["error_chart"]) if chart]
    if not entry["critic_chart"]:
        charts.append("<p class=muted>No critic columns (critic_f, critic_error) in this "
                      "database for this variant: it has no critic, or its rows were rebuilt "
                      "from CSVs that carry only the score.</p>")
    return (f'<details class=variant data-key="{escape(entry["key"])}"'
            f'{" open" if expanded else ""}><summary>'
            f'<span class=swatch style="background:{entry["colour"]}"></span>'
            f'{escape(entry["key"])}: {page_words.runs_text(len(entry["runs"]))}, '
            f'{escape(page_words.seeds_text(entry["seeds"]))}</summary>{table}'
            f'<div class=charts>{"".join(charts)}</div></details>')


def variants_fragment(page: dict[str, Any]) -> str:
    """The heading and one folding section per arm (the first one open)."""
    heading = page_words.variants_heading([len(entry["runs"]) for entry in page["variants"]])
    intro = f"<h2 id=variants-heading>{escape(heading)}</h2>"
    if not page["variants"]:
        return f"{intro}<p class=muted>No runs yet.</p>"
    return intro + "".join(_variant(entry, index == 0)
                           for index, entry in enumerate(page["variants"]))


def comparisons_fragment(page: dict[str, Any]) -> str:
    """The paired comparisons by seed, with the CLI's p-values."""
    if not page["comparisons"]:
        text = page_words.no_pairs_text([entry["variant"] for entry in page["variants"]])
        return f"<p class=muted id=no-pairs>{escape(text)}</p>"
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


def _config_line(arm: run_configs.ArmConfig, key: str, marked: bool) -> str:
    """One ``key = value`` line; ``marked``: highlighted when it differs from the default,
    with the default beside it."""
    line = escape(arm.line(key))
    if not marked:
        return line
    note = escape(arm.default_note(key))
    among = " among" if key in arm.among_arms else ""
    if arm.differs_from_default(key):
        line = f"<mark class=\"differs{among}\">{line}</mark>"
    elif among:
        line = f"<span class=among>{line}</span>"
    return f"{line} <span class=muted>{note}</span>" if note else line


def configs_fragment(page: dict[str, Any]) -> str:
    """Per arm: the settings that differ from docs/method.md §7's defaults, highlighted, those
    that differ among the arms first (run_configs.arm_configs), and the full configuration
    folded below."""
    arms = run_configs.arm_configs([(entry["key"], entry.get("configs") or [])
                                    for entry in page["variants"]])
    colours = {entry["key"]: entry["colour"] for entry in page["variants"]}
    blocks = []
    for arm in arms:
        if arm.shown:
            short = "<pre class=config-short>" + "\n".join(
                _config_line(arm, key, True) for key in arm.shown) + "</pre>"
        else:
            short = "<p class=config-short>the defaults of docs/method.md §7 throughout</p>"
        full = "\n".join(_config_line(arm, key, arm.differs_from_default(key))
                         for key in arm.values)
        blocks.append(
            f'<div class=arm-config data-key="{escape(arm.key)}"><p><span class=swatch '
            f'style="background:{colours.get(arm.key, "#777")}"></span><code>'
            f'{escape(arm.key)}</code></p>{short}<details data-key="config {escape(arm.key)}">'
            f"<summary>full configuration</summary><pre>{full}</pre></details></div>")
    if not blocks:
        return ""
    return ("<h3>run configurations (seed and variant aside)</h3><p>Per arm, what differs "
            "from the defaults of docs/method.md §7 (highlighted, the default beside it), the "
            "settings that differ among the arms first; its full configuration is folded "
            f"below.</p><div class=configs id=configs>{''.join(blocks)}</div>")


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
    configs = configs_fragment(page)
    versions = ", ".join(f"<code>{escape(v)}</code>" for v in page["code_versions"])
    name = page_data.page_data(page)["database"]
    one_run = sum(len(entry["runs"]) for entry in page["variants"]) == 1
    whose = "the run's code version (stored with it)" if one_run else \
        "runs' code versions (stored with the runs)"
    return (f"{''.join(parts)}{configs}<p>{whose}: {versions or '-'}</p>"
            f"<p class=muted>Page made by bfc-results from <code>{escape(name)}</code>.</p>")


_FRAGMENT_FUNCTIONS = {"table": table_fragment, "curves": curves_fragment,
                       "decisions": decisions_fragment,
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
{part("table")}
{part("curves")}
{part("decisions")}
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

