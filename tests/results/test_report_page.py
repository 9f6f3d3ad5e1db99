"""The report page's content on hand-made databases, and a database rebuilt from CSVs."""

from __future__ import annotations

import csv
import gzip
import json
import re
from pathlib import Path

import numpy as np
import pytest

from bfc.coordinator.results import report, report_html, svg
from bfc.coordinator.results.replay import ReplayError, replay_generation
from bfc.coordinator.results.table import table_rows
from bfc.coordinator.store.csv_import import rebuild
from bfc.coordinator.store.reads import open_read_only
from tests.results.test_table_and_curves import make_database


def test_the_page_of_a_known_database(tmp_path: Path) -> None:
    path = tmp_path / "known.db"
    make_database(path)
    reader = open_read_only(path)
    page = report.gather(reader)
    assert [v["variant"] for v in page["variants"]] == ["stepwise", "no_critic"]
    assert page["variants"][0]["seeds"] == [0, 1]
    assert page["variants"][0]["critic_chart"] is None  # no critic_f rows in this database
    assert page["replays"] == []  # and no logging teams
    assert page["experiments"][0]["command"] == "test"
    [pair] = page["comparisons"]  # no_critic against the best, stepwise, on seed 0
    assert (pair["variant"], pair["baseline_variant"], pair["pairs"]) == ("no_critic",
                                                                          "stepwise", 1)
    html = report_html.render(page)
    assert html.count("<tr data-variant=") == 2 and 'id="curves"' in html
    assert "No critic columns" in html and "live-progress" not in html
    assert '<script id=page-data type="application/json">' in html
    assert all(f"id=fragment-{name} " in html for name in report_html.FRAGMENTS)
    assert "location.reload" not in html and str(tmp_path) not in html
    live = report_html.render(page, live=True)
    assert report_html.LIVE_PLACEHOLDER in live and "id=live" in live
    with pytest.raises(ReplayError, match="stored no logging teams"):
        replay_generation(reader, 1, None)


def test_a_chart_draws_every_series_with_its_key() -> None:
    x = np.arange(1000.0)
    chart = svg.line_chart([svg.Series("a", "A", x, np.sin(x), "#000", np.sin(x) - 1,
                                       np.sin(x) + 1),
                            svg.Series("b", "B", x, np.cos(x), "#111", dashed=True)],
                           "t", "x", "y", chart_id="c", legend=True)
    assert chart.count('class="series"') == 2 and 'data-key="b"' in chart
    assert chart.count("<polygon") == 1 and "stroke-dasharray" in chart
    assert len(svg.thin(1000)) <= 300 and svg.thin(1000)[-1] == 999


def _write_csv(path: Path, rows: list[dict], compress: bool = False) -> None:
    opener = gzip.open if compress else open
    with opener(path, "wt", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def test_rebuild_from_csvs_gives_the_same_table(tmp_path: Path) -> None:
    config = json.dumps({"evaluation_episodes": 100, "generations": 300, "seed": 0,
                         "sensing": 0, "variant": "stepwise"})
    _write_csv(tmp_path / "runs.csv", [
        {"run_id": run_id, "variant": "stepwise", "seed": run_id - 1, "sensing": "published",
         "generations": 300, "status": "completed", "config": config, "code_version": "0",
         "created_at": "2026-01-01T00:00:00Z", "finished_at": "2026-01-01T01:00:00Z"}
        for run_id in (1, 2)])
    _write_csv(tmp_path / "scores.csv.gz", [
        {"run_id": run_id, "generation": g, "score": run_id * 2} for run_id in (1, 2)
        for g in range(300)], compress=True)
    _write_csv(tmp_path / "evaluations.csv", [
        {"run_id": run_id, "episodes": 100, "mean_return": 1.0 + run_id, "sd_return": 1.0,
         "created_at": "2026-01-01T01:00:00Z"} for run_id in (1, 2)])
    out = tmp_path / "rebuilt.db"
    counts = rebuild(out, tmp_path / "runs.csv", tmp_path / "scores.csv.gz",
                     tmp_path / "evaluations.csv", "the command", "abc", "the machine")
    assert counts == {"runs": 2, "generations": 600, "evaluations": 2}
    [row] = table_rows(open_read_only(out))
    assert row["converged_mean"] == 3.0 and row["evaluation_mean"] == 2.5
    with pytest.raises(Exception, match="exists"):
        rebuild(out, tmp_path / "runs.csv", tmp_path / "scores.csv.gz", None, "", "", "")


def test_the_live_page_follows_new_rows(tmp_path: Path) -> None:
    from bfc.coordinator.results.serve import LivePage
    from bfc.coordinator.run_records import GenerationRecord
    from bfc.coordinator.store.results_store import ResultsStore, open_database

    path = tmp_path / "live.db"
    make_database(path)
    live = LivePage(path, window=10, rebuild_seconds=0.0, refresh_seconds=1.0)
    live.rebuild_if_due()
    first_version, first = live.version, live.html
    assert "No critic columns" in first and live.progress()["page_ready"]
    writer = ResultsStore(open_database(path), "etest")  # the coordinator, still writing
    writer.add_generation(3, GenerationRecord(10, 7.0, None, 0.0, 0.0, 0.0, 0.0, 1.0, 36.0,
                                              0.0), 11)
    writer.flush()
    live.rebuild_if_due()
    assert live.html == first  # too soon: a rebuild waits 10 x the last one's time
    live.built_at -= 3600.0
    live.rebuild_if_due()
    assert live.version != first_version and live.html != first
    assert live.data is not None and "fragments" in live.data
    progress = live.progress()
    assert [run["generations_done"] for run in progress["runs"]][2] == 11
    assert json.dumps(progress)  # what progress.json serves


def test_charts_scale_have_ticks_and_name_their_lines() -> None:
    """Issue 22: a chart fits a 390-px screen, has more than 3 ticks on x, and names each line
    at its end, labels never overlapping; the twelve arm colours are distinct."""
    from bfc.coordinator.results.colours import PALETTE, style_of

    x = np.arange(6000.0)
    series = [svg.Series(f"arm{k}", f"arm{k}", x, np.full(6000, 1.0 + 0.001 * k), PALETTE[k])
              for k in range(12)]
    chart = svg.line_chart(series, "t", "generation", "G", width=1100, height=460)
    assert "max-width:1100px" in chart and 'width="1100"' not in chart
    assert len(re.findall(r'text-anchor="middle">\d+</text>', chart)) >= 5  # 0, 1000, ... 5000
    heights = sorted(float(y) for y in re.findall(r'class="series end-label".*?y="([\d.]+)"',
                                                  chart))
    assert len(heights) == 12 and min(np.diff(heights)) >= 12.0 - 1e-9
    assert len(set(PALETTE)) == 12
    assert [style_of(k)[1] for k in (0, 7, 8, 11, 12, 20)] == [False, False, True, True,
                                                               True, False]
