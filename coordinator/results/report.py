"""What the HTML report shows, gathered from a results database (``bfc-results report`` and
``serve``): plain dicts and SVG text, turned into a page by report_html.py.

- the Table 1 rows (table.py) and the learning curves of each arm (a variant with its
  settings, labelled as in grouping.py): curves.arm_curves, the same numbers as ``bfc-results
  curves`` (smoothing, band and partial data: docs/method.md §5.2), also as JSON (``"curves"``);
- per arm: its runs and seeds, each run's own curve, the critic's F of the logging episode
  against its G, and the squared critic error (F - G)^2, both means over runs, smoothed;
- paired comparisons by seed of every variant against the best one (compare.py);
- the experiments' commands, code versions and machines, each arm's runs' stored configs
  (run_configs.py shows them);
- replays: a stored logging episode of each variant's best run (replay.py's default: the
  best logged of its last 5 stored), as animation data.
"""

from __future__ import annotations

import json
import math
from typing import Any

from bfc.common.errors import BfcError
from bfc.coordinator.results import compare, page_words, svg, table
from bfc.coordinator.results.colours import style_of
from bfc.coordinator.results.curves import arm_curves, curves_of, legend_label
from bfc.coordinator.results.grouping import selected_runs
from bfc.coordinator.results.replay import replay_generation
from bfc.coordinator.results.report_decisions import study_of
from bfc.coordinator.results.statistics import (
    converged_score,
    finished_note,
    has_converged_window,
    smoothing_text,
)
from bfc.coordinator.store.reads import ResultsReader


def gather(reader: ResultsReader, window: int = 100, include_unfinished: bool = False,
           replays: bool = True, where: dict[str, Any] | None = None,
           only_variants: list[str] | None = None) -> dict[str, Any]:
    """Everything the page shows, for one database (``where``: only runs of these settings,
    see grouping.parse_where; ``only_variants``: only these variants). Its ``"curves"`` are
    curves.curve_data's for the same runs and window, as JSON-ready lists."""
    summaries = selected_runs(reader, where,
                              lambda row: (include_unfinished or row["status"] == "completed")
                              and (only_variants is None or row["variant"] in only_variants))
    evaluations = reader.evaluation_means()
    stored_configs = _stored_configs(reader)
    replay_sizes = reader.replay_bytes()
    arms, used = arm_curves(reader, summaries, window, critics=True)
    smoothed = smoothing_text(used)
    series, variants = [], []
    for index, arm in enumerate(arms):
        group, runs = arm.group, arm.group.runs
        variant, sensing, key = group.variant, group.settings["sensing"], group.label
        colour, dashed = style_of(index)  # as in the curves figure (curves.curves_of)
        score = arm.score
        series.append(svg.Series(key, legend_label(arm), score.generations, score.mean, colour,
                                 score.low, score.high, dashed=dashed))
        run_series = [svg.Series(key, f"run {run['run_id']} (seed {run['seed']})",
                                 points.generations, points.mean,
                                 svg.PALETTE[i % len(svg.PALETTE)], width=1.0)
                      for i, (run, points) in enumerate(zip(runs, arm.run_scores, strict=True))]
        critic_chart = error_chart = None
        if arm.has_critic and arm.critic_f is not None and arm.critic_error is not None:
            critic, error = arm.critic_f, arm.critic_error
            critic_chart = svg.line_chart(
                [svg.Series(key, "G (logged score)", score.generations, score.mean, "#333333",
                            score.low, score.high),
                 svg.Series(key, "critic F (rover 0)", critic.generations, critic.mean, colour,
                            dashed=True)],
                f"critic F against G, {smoothed}",
                "generation", "F and G", width=640, height=300, legend=True)
            error_chart = svg.line_chart(
                [svg.Series(key, "(F - G)^2", error.generations, error.mean, colour, error.low,
                            error.high)],
                f"squared critic error (F - G)^2, {smoothed}",
                "generation", "(F - G)^2", width=640, height=300)
        shown_runs = [{**run, "converged_score": converged_score(run),
                       "converged_ready": has_converged_window(run)}
                      for run in runs]
        best = max(shown_runs, key=lambda run: -math.inf if run["converged_score"] is None
                   else run["converged_score"])
        variants.append({
            "key": key, "variant": variant, "sensing": sensing, "colour": colour,
            "parameters": group.parameters,
            "runs_finished": arm.finished,
            "finished_note": finished_note(arm.runs, arm.finished),
            "runs": [{**run, "evaluation": evaluations.get(run["run_id"]),
                      "evaluated": run["run_id"] in evaluations,
                      "replay_bytes": replay_sizes.get(run["run_id"], 0),
                      "replay_generations": len(reader.replay_generations(
                          run["run_id"]))} for run in shown_runs],
            "seeds": sorted(run["seed"] for run in runs),
            "runs_chart": svg.line_chart(run_series,
                                         page_words.runs_chart_title(len(runs), smoothed),
                                         "generation", "G", width=640, height=300,
                                         legend=len(run_series) <= 12),
            "runs_drawn": arm.drawn,
            "configs": [stored_configs.get(run["run_id"], "{}") for run in runs],
            "critic_chart": critic_chart, "error_chart": error_chart,
            "best_run": best["run_id"],
        })
    page: dict[str, Any] = {
        "database": str(reader.path),
        "window": window,
        "window_used": used,
        "curves": [curve.as_json() for curve in curves_of(arms)],
        "table": table.table_rows(reader, include_unfinished=include_unfinished, where=where,
                                  variants=only_variants),
        "curves_chart": svg.line_chart(
            series, page_words.curves_title([arm.drawn for arm in arms], smoothed),
            "generation", "logged score G", width=1100, height=460, chart_id="curves"),
        "variants": variants,
        "comparisons": comparisons(reader, variants, include_unfinished, where),
        "decisions": study_of(reader, where),
        "experiments": reader.experiments(),
        "configs": sorted({run_config for run_config in _configs(
            reader, None if where is None and only_variants is None
            else {run["run_id"] for run in summaries})}),
        "code_versions": sorted({str(row.get("code_version")) for row in
                                 (reader.run_row(r["run_id"]) or {}
                                  for r in summaries[:1000])}),
        "replays": [],
    }
    if replays:
        for entry in variants:
            try:
                page["replays"].append(replay_generation(reader, entry["best_run"], None)
                                       .as_json())
            except BfcError:
                continue
    return page


def _stored_configs(reader: ResultsReader) -> dict[int, str]:
    """run id -> its stored config (JSON), for every run."""
    return {row["id"]: row["config"] for row in reader.db.query("select id, config from runs")}


def _configs(reader: ResultsReader, run_ids: set[int] | None = None) -> list[str]:
    """The distinct run configs, without the seed and the variant (shown everywhere else), of
    ``run_ids`` (None: of every run)."""
    found = []
    rows = (reader.db.query("select distinct config from runs") if run_ids is None else
            (row for row in reader.db.query("select id, config from runs")
             if row["id"] in run_ids))
    for row in rows:
        config = json.loads(row["config"])
        config.pop("seed", None)
        config.pop("variant", None)
        found.append(json.dumps(config, sort_keys=True))
    return found


def comparisons(reader: ResultsReader, variants: list[dict[str, Any]],
                include_unfinished: bool, where: dict[str, Any] | None = None
                ) -> list[dict[str, Any]]:
    """Every variant against the one with the best converged score, paired by seed."""
    names = list(dict.fromkeys(entry["variant"] for entry in variants))
    if len(names) < 2:
        return []
    best = max(names, key=lambda name: max(
        (run["converged_score"] or -math.inf for entry in variants if entry["variant"] == name
         for run in entry["runs"]), default=-math.inf))
    rows = []
    for name in names:
        if name == best:
            continue
        try:
            rows += compare.compare_rows(reader, None, name, best, include_unfinished, where)
        except (BfcError, ValueError):
            continue
    return rows
