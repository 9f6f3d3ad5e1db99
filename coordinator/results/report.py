"""What the HTML report shows, gathered from a results database (``bfc-results report`` and
``serve``): plain dicts and SVG text, turned into a page by report_html.py.

- the Table 1 rows (table.py) and the learning curves: mean over a group's runs of the logged
  score, smoothed over ``window`` generations, with a 95 % band (curves.py's arithmetic); a
  group is a variant with its sensing mode and parameters, labelled as in grouping.py;
- per group: its runs and seeds, each run's own curve, the critic's F of the logging episode
  against its G, and the squared critic error (F - G)^2, both means over runs, smoothed;
- paired comparisons by seed of every variant against the best one (compare.py);
- the experiments' commands, code versions and machines, the runs' configs;
- replays: the last stored logging episode of each variant's best run, as animation data.
"""

from __future__ import annotations

import json
import math
import warnings
from typing import Any

import numpy as np

from bfc.common.errors import BfcError
from bfc.coordinator.results import compare, svg, table
from bfc.coordinator.results.curves import smooth
from bfc.coordinator.results.grouping import SETTING_KEYS, group_runs, selected_runs
from bfc.coordinator.results.replay import replay_generation
from bfc.coordinator.store.reads import ResultsReader


def _band(matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """Mean over rows (ignoring NaN) and the 1.96 SE half-width (None for one row)."""
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns give NaN, as meant
        counts = np.sum(np.isfinite(matrix), axis=0)
        mean = np.nanmean(matrix, axis=0) if matrix.shape[0] else np.zeros(0)
        if matrix.shape[0] < 2:
            return mean, None
        half = 1.96 * np.nanstd(matrix, axis=0, ddof=1) / np.sqrt(np.maximum(counts, 1))
    return mean, np.where(counts > 1, half, np.nan)


def _stack(rows: list[np.ndarray]) -> np.ndarray:
    length = max((len(row) for row in rows), default=0)
    matrix = np.full((len(rows), length), np.nan)
    for index, row in enumerate(rows):
        matrix[index, :len(row)] = row
    return matrix


def _smooth_rows(matrix: np.ndarray, window: int) -> np.ndarray:
    """curves.smooth, NaN kept where a run has no row (unfinished runs are shorter)."""
    missing = ~np.isfinite(matrix)
    smoothed = smooth(matrix, window)
    smoothed[missing] = np.nan
    return smoothed


def gather(reader: ResultsReader, window: int = 100, include_unfinished: bool = False,
           replays: bool = True, where: dict[str, Any] | None = None,
           only_variants: list[str] | None = None) -> dict[str, Any]:
    """Everything the page shows, for one database (``where``: only runs of these settings,
    see grouping.parse_where; ``only_variants``: only these variants)."""
    summaries = selected_runs(reader, where,
                              lambda row: (include_unfinished or row["status"] == "completed")
                              and (only_variants is None or row["variant"] in only_variants))
    evaluations = reader.evaluation_means()
    replay_sizes = reader.replay_bytes()
    # by variant, sensing and parameters (runs of other lengths share a curve, as before)
    keys = [key for key in SETTING_KEYS if key != "generations"]
    curves, variants = [], []
    for index, group in enumerate(group_runs(summaries, keys)):
        variant, sensing, key = group.variant, group.settings["sensing"], group.label
        colour = svg.PALETTE[index % len(svg.PALETTE)]
        runs = group.runs
        columns = [reader.run_columns(run["run_id"], ("score", "critic_f", "critic_error"))
                   for run in runs]
        scores = _smooth_rows(_stack([c[0] for c in columns]), window)
        critic_f = _smooth_rows(_stack([c[1] for c in columns]), window)
        critic_error = _smooth_rows(_stack([c[2] for c in columns]), window)
        mean, half = _band(scores)
        x = np.arange(scores.shape[1])
        low, high = (None, None) if half is None else (mean - half, mean + half)
        curves.append(svg.Series(key, f"{key}, n={len(runs)}", x, mean, colour, low, high))
        run_series = [svg.Series(key, f"run {run['run_id']} (seed {run['seed']})", x,
                                 scores[i], svg.PALETTE[i % len(svg.PALETTE)], width=1.0)
                      for i, run in enumerate(runs)]
        has_critic = bool(np.isfinite(critic_f).any())
        critic_chart = error_chart = None
        if has_critic:
            f_mean, _ = _band(critic_f)
            critic_chart = svg.line_chart(
                [svg.Series(key, "G (logged score)", x, mean, "#333333", low, high),
                 svg.Series(key, "critic F (rover 0)", x, f_mean, colour, dashed=True)],
                f"{key}: critic F against G (mean over runs, {window}-gen. average)",
                "generation", "F and G", width=640, height=300, legend=True)
            e_mean, e_half = _band(critic_error)
            e_low, e_high = (None, None) if e_half is None else (e_mean - e_half,
                                                                 e_mean + e_half)
            error_chart = svg.line_chart(
                [svg.Series(key, "(F - G)^2", x, e_mean, colour, e_low, e_high)],
                f"{key}: squared critic error (F - G)^2, {window}-gen. average", "generation",
                "(F - G)^2", width=640, height=300)
        best = max(runs, key=lambda run: -math.inf if run["converged_score"] is None
                   else run["converged_score"])
        variants.append({
            "key": key, "variant": variant, "sensing": sensing, "colour": colour,
            "parameters": group.parameters,
            "runs": [{**run, "evaluation": evaluations.get(run["run_id"]),
                      "evaluated": run["run_id"] in evaluations,
                      "replay_bytes": replay_sizes.get(run["run_id"], 0),
                      "replay_generations": len(reader.replay_generations(
                          run["run_id"]))} for run in runs],
            "seeds": sorted(run["seed"] for run in runs),
            "runs_chart": svg.line_chart(run_series, f"{key}: each run's logged score "
                                         f"({window}-gen. average)", "generation",
                                         "G", width=640, height=300,
                                         legend=len(run_series) <= 12),
            "critic_chart": critic_chart, "error_chart": error_chart,
            "best_run": best["run_id"],
        })
    page: dict[str, Any] = {
        "database": str(reader.path),
        "window": window,
        "table": table.table_rows(reader, include_unfinished=include_unfinished, where=where,
                                  variants=only_variants),
        "curves_chart": svg.line_chart(
            curves, f"Learning curves: mean over runs, {window}-generation average, 95 % band",
            "generation", "logged score G", width=1100, height=460, chart_id="curves"),
        "variants": variants,
        "comparisons": comparisons(reader, variants, include_unfinished, where),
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
