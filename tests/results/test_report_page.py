"""The report page's content on hand-made databases, and a database rebuilt from CSVs."""

from __future__ import annotations

import csv
import gzip
import html as html_text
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


def make_arms_database(path: Path, single: bool = False) -> None:
    """Arms that differ in their parameters, all with coupling 3 and 300 generations (both
    not the defaults of docs/method.md §7).

    stepwise population=30 (reinserted 22): seeds 0 and 1, scores 2 and 4 everywhere;
    stepwise population=50 (reinserted 37, the defaults): seed 0, score 3;
    bidi_ens_td_lambda population=30: seed 0, score 5, evaluation_episodes 5.
    ``single``: only the first run, of the first arm.
    """
    from bfc.common.parameters import CemParameters, DomainParameters, Parameters
    from bfc.coordinator.run_records import GenerationRecord, RunConfig
    from bfc.coordinator.store.results_store import ResultsStore, open_database

    def parameters(population: int) -> Parameters:
        return Parameters(domain=DomainParameters(coupling=3),
                          cem=CemParameters(population=population,
                                            reinserted=3 * population // 4))

    configs = [(RunConfig("stepwise", 0, 0, 300, parameters=parameters(30)), 2.0),
               (RunConfig("stepwise", 1, 0, 300, parameters=parameters(30)), 4.0),
               (RunConfig("stepwise", 0, 0, 300, parameters=parameters(50)), 3.0),
               (RunConfig("bidi_ens_td_lambda", 0, 0, 300, 5, parameters=parameters(30)),
                5.0)]
    if single:
        configs = configs[:1]
    db = open_database(path)
    store = ResultsStore(db, "etest")
    store.create_experiment("test", "0", "host")
    ids = store.create_runs([(config, "published") for config, _ in configs], "0")
    for run_id, (config, score) in zip(ids, configs, strict=True):
        for generation in range(config.generations):
            store.add_generation(run_id, GenerationRecord(
                generation, score * generation / 300, None, 0.0, 0.0, 0.0, 0.0, None, None,
                0.0), generation + 1)
        store.set_status(run_id, "completed")
    store.flush()
    db.close()


def _texts(html: str) -> str:
    """The page's words: its HTML without scripts, styles and tags."""
    body = re.sub(r"<(script|style)[^>]*>.*?</\1>", "", html, flags=re.S)
    return re.sub(r"\s+", " ", html_text.unescape(re.sub(r"<[^>]+>", " ", body)))


BAND_AND_INTERVAL_WORDS = ("band", "interval", "95 %", "mean over runs", "each run's")


def test_a_page_of_one_run_names_no_band_and_no_interval(tmp_path: Path) -> None:
    """Issue 22: one run has no band and no interval, so no text of its page names one."""
    path = tmp_path / "one.db"
    make_arms_database(path, single=True)
    html = report_html.render(report.gather(open_read_only(path)))
    words = _texts(html)
    # the replays' paragraph aside (helper "replays" words it)
    words = words[:words.index(" Replays ")] + words[words.index("Command, configuration"):]
    for word in BAND_AND_INTERVAL_WORDS:
        assert word not in words, word
    assert "Converged score of one run" in words and "Table 1" not in words
    assert "The run's logged score, moving average over 75 generations." in words
    assert "Learning curve: the run's logged score, moving average of 75 generations" in words
    assert "The run's logged score, moving average of 75 generations" in words
    assert "The run: its curve" in words and "1 run, seed 0" in words
    assert "<th>converged</th><th>final evaluation</th>" in html
    assert "this page has one variant" in words
    assert "the run's code version" in words


def test_a_page_of_several_runs_keeps_its_band_and_interval_words(tmp_path: Path) -> None:
    path = tmp_path / "arms.db"
    make_arms_database(path)
    page = report.gather(open_read_only(path))
    assert [entry["runs_drawn"] for entry in page["variants"]] == [1, 2, 1]
    words = _texts(report_html.render(page))
    assert "Converged scores" in words and "Table 1" not in words
    assert "then the mean over runs ± 95 % t interval" in words
    assert "A row of one run has no interval and no overlap check." in words
    assert "the band is the mean over runs ± 95 % t interval at each generation." in words
    assert "An arm of one run is its run's score, with no band." in words
    assert "Learning curves: mean over runs, 95 % t band" in words
    assert "converged (± 95 % t)" in words
    assert "Variants: runs, seeds" in words and "2 runs, seeds 0, 1" in words


def test_the_words_for_each_count_of_runs() -> None:
    from bfc.coordinator.results import page_words

    assert [page_words.runs_shown(counts) for counts in ([1], [1, 1], [2, 1], [2, 3], [])] == [
        page_words.ONE_RUN, page_words.ONE_PER_ARM, page_words.SOME_SINGLE,
        page_words.SEVERAL, page_words.SEVERAL]
    paper_rows = [{"runs": 1, "paper_configuration": True}]
    assert page_words.table_heading(paper_rows) == ("Converged score of one run (the paper's "
                                                    "Table 1 configuration)")
    assert page_words.table_heading([{"runs": 10, "paper_configuration": True}]) == \
        "Table 1: converged scores"
    for counts in ([1], [1, 1]):
        text = page_words.curves_paragraph(counts, 75) + page_words.curves_title(counts, "s")
        assert "band" not in text and "interval" not in text and "mean" not in text
    rows = [{"runs": 1}, {"runs": 1}]
    assert page_words.table_header("converged", rows) == "converged"
    assert "interval" not in page_words.table_paragraph(rows)
    assert page_words.variants_heading([3]).startswith("The variant: its runs")


def test_each_arm_shows_what_differs_from_the_defaults_first(tmp_path: Path) -> None:
    """Issue 22: per arm, the settings that differ among the arms (population, reinserted)
    first, then those that differ from docs/method.md §7's defaults (generations 300,
    coupling 3); the full configuration folded below."""
    from bfc.coordinator.results import run_configs

    path = tmp_path / "arms.db"
    make_arms_database(path)
    page = report.gather(open_read_only(path))
    arms = run_configs.arm_configs([(entry["key"], entry["configs"])
                                    for entry in page["variants"]])
    assert [arm.key for arm in arms] == ["bidi_ens_td_lambda population=30 reinserted=22",
                                         "stepwise population=30 reinserted=22",
                                         "stepwise population=50 reinserted=37"]
    # evaluation_episodes differs among the arms too (5 for bidi_ens_td_lambda, 100 else)
    among = ["evaluation_episodes", "cem.population", "cem.reinserted"]
    assert [arm.shown for arm in arms] == [
        [*among, "generations", "domain.coupling"]] * 3
    bidi, thirty, fifty = arms
    assert thirty.line("cem.population") == "cem.population = 30"
    assert thirty.default_note("cem.population") == "(default 50)"
    assert fifty.default_note("cem.population") == "(the default)"
    assert not fifty.differs_from_default("cem.reinserted")
    assert bidi.line("evaluation_episodes") == "evaluation_episodes = 5"
    assert thirty.line("sensing") == 'sensing = "published"'
    assert len(thirty.values) == 3 + 15  # every setting in the full configuration
    html = report_html.provenance_fragment(page)
    block = html[html.index('data-key="stepwise population=30 reinserted=22"'):
                 html.index('data-key="stepwise population=50 reinserted=37"')]
    short = block[block.index("config-short"):block.index("<details")]
    assert short.index("cem.population = 30") < short.index("generations = 300")
    assert '<mark class="differs among">cem.population = 30</mark>' in short
    assert '<mark class="differs">domain.coupling = 3</mark>' in short
    assert "domain.rovers" not in short and "domain.rovers = 4" in block  # folded: the rest
    fifty_block = html[html.index('data-key="stepwise population=50 reinserted=37"'):]
    assert '<span class=among>cem.population = 50</span>' in fifty_block
    assert '<details data-key="config stepwise population=30 reinserted=22">' in block


def test_an_old_config_has_the_default_parameters_and_sensing_by_name() -> None:
    from bfc.coordinator.results import run_configs

    flat = run_configs.flat_config(json.dumps({"evaluation_episodes": 100,
                                               "generations": 6000, "seed": 3, "sensing": 1,
                                               "variant": "stepwise"}))
    assert flat["sensing"] == "corrected" and "seed" not in flat and "variant" not in flat
    assert flat["domain.coupling"] == 2 and list(flat)[:3] == ["sensing", "generations",
                                                               "evaluation_episodes"]
    [arm] = run_configs.arm_configs([("stepwise", [json.dumps(
        {"generations": 6000, "sensing": "published", "evaluation_episodes": 100})])])
    assert arm.shown == []
    with pytest.raises(ValueError):
        run_configs.flat_config("[1, 2]")
