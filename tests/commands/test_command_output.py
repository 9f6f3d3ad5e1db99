"""Issue 15: one test per rough edge (commands, their output and exit codes).

``bfc-results`` runs in this process (typer's CliRunner on its app, what the console script
calls): its output and exit code are the command's. The worker's retry warning is checked on a
real process, since Zenoh's own log lines go to the process's stderr, past Python."""

from __future__ import annotations

import json
import sqlite3
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
from typer.testing import CliRunner

from bfc.common.errors import StorageError
from bfc.coordinator.results.cli import app as results_app
from bfc.coordinator.run_records import GenerationRecord, RunConfig
from bfc.coordinator.store.results_store import ResultsStore, open_database
from bfc.coordinator.store.run_config import config_from_json, config_to_json
from tests.support.processes import environment


def flat(text: str) -> str:
    """Text without rich's error box and line wrapping."""
    return " ".join(text.replace("│", " ").split())


@dataclass
class Done:
    """What ``bfc-results ARGUMENTS`` printed and exited with."""

    returncode: int
    stdout: str
    stderr: str


def results(*arguments: str) -> Done:
    done = CliRunner().invoke(results_app, list(arguments))
    if done.exception is not None and not isinstance(done.exception, SystemExit):
        raise done.exception  # a crash, not an exit code
    return Done(done.exit_code, done.stdout, done.stderr)


def sweep_database(path: Path, scores: dict[tuple[str, int], float], generations: int = 300,
                   repeat: int = 1) -> list[int]:
    """Completed runs logging a constant score; each (variant, seed) ``repeat`` times."""
    db = open_database(path)
    store = ResultsStore(db, "etest")
    store.create_experiment("test", "0", "host", {"python": "3.x"})
    keys = [key for key in scores for _ in range(repeat)]
    ids = store.create_runs(((RunConfig(v, s, 0, generations), "published") for v, s in keys),
                            "0")
    for run_id, key in zip(ids, keys, strict=True):
        for generation in range(generations):
            store.add_generation(run_id, GenerationRecord(
                generation, scores[key] + 0.001 * generation, 0.5, 1.5, 2.5, 0.0, 0.0, None,
                None, 0.01), generation + 1)
        store.set_status(run_id, "completed")
    store.flush()
    db.close()
    return ids


# -- 1. statistics count distinct seeds ---------------------------------------------------------

def test_a_seed_run_twice_counts_once(tmp_path: Path) -> None:
    path = tmp_path / "twice.db"
    sweep_database(path, {("stepwise", 0): 4.5}, repeat=2)
    [row] = json.loads(results("table", "--db", str(path), "--json").stdout)
    assert row["runs"] == 1 and row["seeds"] == [0] and row["duplicate_runs_ignored"] == 1
    assert row["converged_ci95"] is None  # one seed: no interval, not a zero-width one


# -- 2. completed runs keep a few KB ------------------------------------------------------------

def test_a_completed_run_keeps_its_final_state_not_its_checkpoint(tmp_path: Path) -> None:
    from bfc.coordinator import run_checkpoints as checkpoint
    from bfc.coordinator.run import Run
    from bfc.coordinator.run_checkpoints import dump_final
    from bfc.coordinator.store.final_state import load_final

    db = open_database(tmp_path / "r.db")
    store = ResultsStore(db, "etest")
    store.create_experiment("t", "0", "h")
    config = RunConfig("stepwise", 0, 0, 1, 0)
    [run_id] = store.create_runs([(config, "published")], "0")
    run = Run(run_id, config)
    store.add_checkpoint(run_id, 0, checkpoint.dump(run))
    store.flush()
    big = db.execute("select length(state) from checkpoints").fetchone()[0]
    run.step = 2  # finished: the service loop then stores this in place of the checkpoint
    store.add_final_state(run_id, run.step, dump_final(run))
    store.flush()
    assert db.execute("select count(*) from checkpoints").fetchone()[0] == 0
    [(small, blob)] = db.execute("select length(state), state from final_states").fetchall()
    assert small < 30_000 < big
    final = load_final(blob)
    assert (final["move_alpha"] == run.cem_state.move_alpha).all()
    before, after = store.compact(least_bytes=1)
    assert after < before


# -- 5. a missing directory ---------------------------------------------------------------------

def test_a_database_in_a_missing_directory_says_so(tmp_path: Path) -> None:
    with pytest.raises(StorageError, match="directory .*nowhere does not exist"):
        open_database(tmp_path / "nowhere" / "r.db")


# -- 6. resume's rate ---------------------------------------------------------------------------

def test_the_rate_counts_only_generations_done_by_this_process() -> None:
    from bfc.coordinator.app.progress import ProgressDisplay

    # one run of 4000 generations, 1717 of them restored
    display = ProgressDisplay([1], 4000, 1717, False, "e", "tcp/x:1", Path("r.db"))
    started = display._started
    assert display.rate(1717, started + 1.0) is None
    assert display.rate(1717 + 20, started + 2.0) == 10.0


# -- 7. sensing names in the stored config ------------------------------------------------------

def test_stored_config_names_the_sensing_mode_and_legacy_codes_still_load(tmp_path: Path) -> None:
    config = RunConfig("stepwise", 3, 1, 50)
    text = config_to_json(config)
    assert json.loads(text)["sensing"] == "corrected"
    assert config_from_json(text) == config
    legacy = json.dumps({"variant": "stepwise", "seed": 3, "sensing": 1, "generations": 50,
                         "evaluation_episodes": 100})
    assert config_from_json(legacy) == config
    db = open_database(tmp_path / "r.db")
    store = ResultsStore(db, "etest")
    store.create_experiment("t", "0", "h")
    store.create_runs([(config, "corrected")], "0")
    db.execute("update runs set config = ?", [legacy])  # a database from before the fix
    from bfc.coordinator.run_checkpoints import restore_run

    [run_id] = store.unfinished_run_ids()
    config_text, blob = store.run_config_and_checkpoint(run_id)
    assert restore_run(run_id, config_text, blob).config == config


# -- 8, 9, 10. curves ---------------------------------------------------------------------------

ELEVEN = ["bidi_ens_td_lambda", "bidi_ens_td0", "bidi_ens_td1", "bidi_td_lambda",
          "sarsa_ens_td_lambda", "sarsa_td_lambda", "adv_ens_td_lambda", "stepwise_ens",
          "stepwise", "trajwise", "no_critic"]


@pytest.mark.slow
def test_curves_write_real_pdf_and_svg_and_nothing_when_empty(tmp_path: Path) -> None:
    path = tmp_path / "r.db"
    sweep_database(path, {("stepwise", 0): 1.0, ("stepwise", 1): 2.0})
    pdf, svg = tmp_path / "c.pdf", tmp_path / "c.svg"
    assert results("curves", "--db", str(path), "--out", str(pdf)).returncode == 0
    assert pdf.read_bytes()[:5] == b"%PDF-"
    assert results("curves", "--db", str(path), "--out", str(svg), "--paper").returncode == 0
    assert b"<svg" in svg.read_bytes()[:500]
    empty = tmp_path / "empty.png"
    done = results("curves", "--db", str(path), "--out", str(empty), "--variant", "no_critic")
    assert done.returncode == 1 and "not written" in done.stderr and not empty.exists()
    bad = results("curves", "--db", str(path), "--out", str(tmp_path / "c.jpeg"))
    assert bad.returncode == 2 and "c.jpeg" in bad.stderr and ".pdf" in bad.stderr


def test_curves_are_distinct_start_at_full_windows_and_stay_above_zero(tmp_path: Path) -> None:
    from bfc.coordinator.results.curves import curve_data
    from bfc.coordinator.store.reads import open_read_only

    path = tmp_path / "r.db"
    sweep_database(path, {(name, seed): 0.01 for name in ELEVEN for seed in (0, 1)})
    db = sqlite3.connect(path)  # make seed 1 noisy so that the band would cross 0
    db.execute("update generations set score = case when run_id % 2 = 0 then 0.9 else 0 end")
    db.commit()
    db.close()
    curves, window = curve_data(open_read_only(path), window=50)
    assert window == 50 and len(curves) == 11
    assert len({(curve.colour, curve.style) for curve in curves}) == 11
    assert len({curve.colour for curve in curves}) == 11  # stepwise_ens is not stepwise's shade
    for curve in curves:
        assert curve.generations[0] == 49  # no partial windows, no spike at generation 0
        assert curve.low is not None and (curve.low >= 0).all()
    chosen, _ = curve_data(open_read_only(path), 50, ["stepwise", "no_critic"])
    assert [curve.variant for curve in chosen] == ["stepwise", "no_critic"]


# -- 11, 12. table columns and statistics -------------------------------------------------------

def test_table_shows_generations_and_the_paper_only_for_its_configuration(tmp_path: Path) -> None:
    short, paper = tmp_path / "short.db", tmp_path / "paper.db"
    seeds = {("stepwise", seed): 3.4 + 0.05 * seed for seed in range(3)}
    sweep_database(short, seeds, generations=300)
    sweep_database(paper, seeds, generations=6000)
    [row] = json.loads(results("table", "--db", str(short), "--json").stdout)
    assert row["generations"] == 300 and row["paper_mean"] is None
    text = " ".join(results("table", "--db", str(short)).stdout.split())
    assert "300 generations" in text and "no row has the paper's configuration" in text
    assert "95 % t" in text
    [row] = json.loads(results("table", "--db", str(paper), "--json").stdout)
    assert row["paper_mean"] == 3.5 and row["agrees_with_paper"] is not None
    # n = 3: t(0.975, 2) = 4.303 x SE, while the paper comparison keeps 1.96 x SE
    assert abs(row["converged_ci95"] / row["converged_se196"] - 4.3027 / 1.96) < 1e-3
    assert "1.96 SE" in results("table", "--db", str(paper)).stdout


def test_compare_reports_paired_tests(tmp_path: Path) -> None:
    path = tmp_path / "r.db"
    scores = {("stepwise", seed): 2.0 + seed for seed in range(6)}
    scores |= {("no_critic", seed): 1.0 + seed + 0.1 * seed for seed in range(6)}
    sweep_database(path, scores)
    done = results("compare", "--db", str(path), "--variant", "stepwise",
                   "--baseline-variant", "no_critic", "--json")
    [row] = json.loads(done.stdout)
    from scipy import stats

    differences = [scores[("stepwise", s)] - scores[("no_critic", s)] for s in range(6)]
    assert abs(row["paired_t_p"] - stats.ttest_1samp(differences, 0).pvalue) < 1e-12
    assert abs(row["wilcoxon_p"] - stats.wilcoxon(differences).pvalue) < 1e-12
    table = results("compare", "--db", str(path), "--variant", "stepwise",
                    "--baseline-variant", "no_critic").stdout
    assert "Wilcoxon p" in table and "paired t p" in table


# -- 13, 14. generations and conflicting formats ------------------------------------------------

def test_generations_thins_and_shows_every_column(tmp_path: Path) -> None:
    path = tmp_path / "r.db"
    [run_id] = sweep_database(path, {("stepwise", 0): 1.0})
    rows = json.loads(results("generations", str(run_id), "--db", str(path), "--json",
                              "--every", "100").stdout)
    assert [row["generation"] for row in rows] == [0, 100, 200, 299]
    assert {"mean_fitness", "best_fitness", "train_seconds"} <= set(rows[0])
    csv_text = results("generations", str(run_id), "--db", str(path), "--csv", "--last",
                       "5").stdout.splitlines()
    assert len(csv_text) == 6 and "train_seconds" in csv_text[0]
    table = results("generations", str(run_id), "--db", str(path), "--last", "3").stdout
    assert "mean_fitness" in table and "best_fitness" in table and "train_seconds" in table
    assert "297" in table and "296" not in table


def test_json_with_markdown_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "r.db"
    sweep_database(path, {("stepwise", 0): 1.0})
    done = results("table", "--db", str(path), "--json", "--markdown")
    assert done.returncode == 2 and "exclude each other" in flat(done.stderr) and not done.stdout


# -- 15. the worker's retry warning -------------------------------------------------------------

@pytest.mark.integration
@pytest.mark.slow
def test_the_retry_warning_is_one_plain_line_and_verbose_has_the_detail() -> None:
    from tests.support.processes import free_port

    command = [sys.executable, "-m", "bfc.workers.cli", "--connect",
               f"tcp/127.0.0.1:{free_port()}", "--idle-exit", "0.5"]
    # the plain worker and the verbose one at once
    plain, verbose = (subprocess.Popen(each, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                       text=True, env=environment(), stdin=subprocess.DEVNULL)
                      for each in (command, [*command, "--verbose"]))
    _, plain_stderr = plain.communicate(timeout=120)
    _, verbose_stderr = verbose.communicate(timeout=120)
    warnings = [line for line in plain_stderr.splitlines() if "retrying in" in line]
    assert warnings and all(".rs:" not in line for line in warnings), plain_stderr
    assert "no coordinator at" in warnings[0] and ".rs:" not in plain_stderr
    assert "zenoh said:" in verbose_stderr


# -- 16. the progress layout --------------------------------------------------------------------

@pytest.mark.parametrize("width", [80, 100, 160, 200])
def test_progress_lines_fit_the_width_and_keep_count_eta_and_elapsed(width: int) -> None:
    from bfc.coordinator.app.progress import layout

    lines = layout(width, 1234, 3300, 41.0, 62.0, "workers 2 local + 0 remote",
                   "score 3.21 (mean of last 100 gen, over runs)")
    assert all(len(line) <= width for line in lines)
    text = "\n".join(lines)
    for part in ("1234/3300", "ETA 0:00:50", "0:01:02 elapsed", "#", "mean of last 100 gen"):
        assert part in text


# -- 17. conventions ----------------------------------------------------------------------------

@pytest.mark.integration  # the version asks git for the commit
def test_version_and_did_you_mean_and_completion() -> None:
    from bfc.coordinator.app.commands import app as coordinator_app
    from bfc.coordinator.results.cli import app as results_app
    from bfc.workers.cli import app as worker_app

    for app, name in ((coordinator_app, "bfc-coordinator"), (results_app, "bfc-results"),
                      (worker_app, "bfc-worker")):
        result = CliRunner().invoke(app, ["--version"])
        assert result.exit_code == 0 and result.output.startswith(f"{name} 0."), result.output
    mistyped = CliRunner().invoke(coordinator_app, ["start", "--variant", "bidi_ens_td_lamda"])
    assert mistyped.exit_code == 2
    assert "did you mean 'bidi_ens_td_lambda'" in flat(mistyped.output), mistyped.output
    assert "--install-completion" in CliRunner().invoke(coordinator_app, ["--help"]).output
    readme = (Path(__file__).resolve().parents[2] / "deploy" / "README.md").read_text()
    assert "git+..." not in readme


def test_status_json_names_each_runs_variant_and_seed() -> None:
    from bfc.coordinator.app.status_command import _status_body

    body = _status_body({"exp": "e1", "workers": 1, "local_threads": 2,
                         "runs": [[1, 10, 300, "stepwise", 4], [2, 5, 300]]})
    assert body["runs"][0] == {"run_id": 1, "variant": "stepwise", "seed": 4, "done": 10,
                               "generations": 300, "arm": "stepwise", "last_score": None}
    assert body["runs"][1]["variant"] is None and body["generations_done"] == 15
    assert body["rate"] is None  # an older coordinator sends no rate


def test_status_gives_rate_eta_and_scores_on_one_machine() -> None:
    """Issue 22: a single coordinator's status has a rate, an ETA and each run's last logged
    score, not only joined processes."""
    from bfc.coordinator.app.status_command import _eta, _status_body
    from bfc.coordinator.service.status import RecentRate

    rate = RecentRate(seconds=30.0)
    assert rate.add(0, now=100.0) == 0.0
    assert rate.add(50, now=110.0) == 5.0
    assert rate.add(150, now=130.0) == 5.0  # (150 - 0) / 30
    # 115 is the window's start: the sample at 110 is the oldest one kept
    assert rate.add(200, now=145.0) == 150 / 35
    body = _status_body({"exp": "e1", "runs": [[1, 100, 300, "stepwise", 4, "stepwise", 2.0],
                                               [2, 0, 300, "stepwise", 5, "stepwise", None]],
                         "rate": 4.0})
    assert body["rate"] == 4.0 and body["runs"][0]["last_score"] == 2.0
    assert body["runs"][1]["last_score"] is None
    assert _eta(body) == "ETA 0:02:05"  # 500 generations left at 4 per second
    assert _eta({**body, "rate": 0.0}).startswith("no ETA yet")


# -- 18. the environment of each experiment -----------------------------------------------------

def test_runs_json_shows_the_environment(tmp_path: Path) -> None:
    from bfc.coordinator.app.provenance import provenance_record

    record = provenance_record()
    assert {"python", "packages", "host", "machine", "cpu_count"} <= set(record)
    assert {"numpy", "numba", "eclipse-zenoh"} <= set(record["packages"])
    path = tmp_path / "r.db"
    sweep_database(path, {("stepwise", 0): 1.0})
    [row] = json.loads(results("runs", "--db", str(path), "--json").stdout)
    assert row["environment"] == {"python": "3.x"} and row["code_version"] == "0"


def test_elapsed_clock() -> None:
    from bfc.coordinator.app.progress import clock

    assert clock(3725.9) == "1:02:05" and clock(None) == "-:--:--"
    # whole seconds, cut rather than rounded; never negative; hours do not wrap at a day
    assert clock(59.99) == "0:00:59" and clock(60) == "0:01:00"
    assert clock(-3.0) == "0:00:00" and clock(100 * 3600 + 1) == "100:00:01"
