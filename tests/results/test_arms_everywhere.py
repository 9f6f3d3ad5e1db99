"""Runs carry their arm everywhere (issue 21): a grid study's runs are named by the variant and
the settings that differ in the end-of-run summary, ``runs`` (table, Markdown, JSON with the
config), ``status`` and the replay titles; ``compare --baseline-where`` pairs arms across
parameter values seed by seed; a comparison of a group with itself is refused in one line.

The grid is a real sweep, ``bfc-coordinator start --config FILE`` over Zenoh on loopback
(in this process, so the kernels of the session's warm-up serve it): 2 variants x
``domain.coupling = [1, 2]`` x 2 seeds x 4 generations. Its scores are what the runs made;
every expected number is recomputed here from the stored generations. The comparisons whose
numbers are checked by hand use a database written by the store (constant scores chosen here).
"""

from __future__ import annotations

import json
import logging
import sqlite3
import uuid
from pathlib import Path

import pytest
from typer.testing import CliRunner

from bfc.common.parameters import CemParameters, DomainParameters, Parameters
from bfc.coordinator.results.cli import app
from bfc.coordinator.run_records import GenerationRecord, RunConfig
from bfc.coordinator.store.results_store import ResultsStore, open_database
from tests.support.processes import free_port, start_coordinator

runner = CliRunner()
VARIANTS = ("bidi_ens_td_lambda", "sarsa_td_lambda")  # Table 1 order
#: t(0.975, 1) and t(0.975, 2), from a table of Student's t
T_1, T_2 = 12.7062047, 4.30265273

GRID = """\
variant = ["bidi_ens_td_lambda", "sarsa_td_lambda"]
runs = 2
generations = 4
evaluation_episodes = 5

[service]
workers = 1

[grid]
"domain.coupling" = [1, 2]
"""


def invoke(*arguments: str) -> tuple[int, str, str]:
    done = runner.invoke(app, list(arguments))
    assert done.exception is None or isinstance(done.exception, SystemExit), done.output
    return done.exit_code, done.stdout, done.stderr


def start_with_summary(config: Path, db: Path) -> tuple[int, str]:
    """``bfc-coordinator start --config CONFIG --db DB`` in this process, not quiet, on an
    80-column stream that is not a terminal: (exit code, stderr with the summary)."""
    from bfc.coordinator.app.commands import app as coordinator_app

    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    try:
        done = CliRunner().invoke(coordinator_app, [
            "start", "--config", str(config), "--db", str(db),
            "--listen", f"tcp/127.0.0.1:{free_port()}", "--procs", "1"], env={"COLUMNS": "80"})
    finally:
        for handler in root.handlers:  # the command's logging.basicConfig ends with it
            if handler not in handlers:
                root.removeHandler(handler)
        root.setLevel(level)
    if done.exception is not None and not isinstance(done.exception, SystemExit):
        raise done.exception
    return done.exit_code, done.stderr


@pytest.fixture(scope="module")
def sweep(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str, dict[int, dict]]:
    """(the grid's database, what start wrote to stderr, run id -> variant, coupling, seed
    and converged score recomputed from the stored generations)."""
    folder = tmp_path_factory.mktemp("grid")
    config = folder / "study.toml"
    config.write_text(GRID)
    db = folder / "grid.db"
    code, stderr = start_with_summary(config, db)
    assert code == 0, stderr
    connection = sqlite3.connect(db)
    runs = {}
    for run_id, variant, seed, stored in connection.execute(
            "select id, variant, seed, config from runs order by id"):
        scores = [row[0] for row in connection.execute(
            "select score from generations where run_id = ? order by generation desc "
            "limit 250", [run_id])]
        runs[run_id] = {"variant": variant, "seed": seed,
                        "coupling": json.loads(stored)["parameters"]["domain"]["coupling"],
                        "score": sum(scores) / len(scores)}
    connection.close()
    assert len(runs) == 8 and {run["coupling"] for run in runs.values()} == {1, 2}
    return db, stderr, runs


def _run_of(runs: dict[int, dict], variant: str, coupling: int, seed: int) -> int:
    [run_id] = [run_id for run_id, run in runs.items()
                if (run["variant"], run["coupling"], run["seed"]) == (variant, coupling, seed)]
    return run_id


def test_the_summary_names_each_run_by_its_arm_and_gives_each_arm_its_interval(sweep) -> None:
    db, stderr, runs = sweep
    lines = stderr.splitlines()
    start = lines.index(
        "per run: status generations/planned: converged score (mean of the last 250)")
    summary = lines[start:]
    expected = [lines[start]]
    for run_id, run in runs.items():
        expected.append(f"run {run_id}: {run['variant']} coupling={run['coupling']} seed "
                        f"{run['seed']}, completed 4/4: {run['score']:.3f}")
    expected.append("per arm: runs completed, mean converged score ± 95 % t interval over runs")
    for variant in VARIANTS:
        for coupling in (1, 2):
            first, second = (runs[_run_of(runs, variant, coupling, seed)]["score"]
                             for seed in (0, 1))
            # two runs: SD |a - b| / sqrt 2, SE |a - b| / 2
            half = T_1 * abs(first - second) / 2
            expected.append(f"  {variant} coupling={coupling}: 2/2 completed, "
                            f"{(first + second) / 2:.2f} ± {half:.2f}")
    command = f"bfc-results table --db {db}"
    expected += [f"next: {command}"] if len(command) + 6 <= 80 else ["next:", command]
    assert summary == expected
    # runs 1 and 5 (the same variant and seed, another coupling) are not named alike
    names = [line.split(",")[0].split(": ", 1)[1] for line in summary[1:9]]
    assert len(set(names)) == 8
    assert all(len(line) <= 80 for line in summary if line != command)


def test_runs_name_the_arm_in_the_table_markdown_and_json(sweep) -> None:
    db, _, runs = sweep
    code, terminal, _ = invoke("runs", "--db", str(db))
    assert code == 0
    for run_id, run in runs.items():
        assert any(line.split("│")[1:3] == [f" {run_id:>3} ",
                                            f" {run['variant']} coupling={run['coupling']}"
                                            .ljust(31)]
                   for line in terminal.splitlines() if "│" in line), (run_id, terminal)
    code, markdown, _ = invoke("runs", "--db", str(db), "--markdown")
    assert code == 0
    rows = markdown.splitlines()[2:]
    assert rows == [f"| {run_id} | {run['variant']} coupling={run['coupling']} | {run['seed']} "
                    f"| published | completed | 4/4 | {run['score']:.3f} |"
                    for run_id, run in runs.items()]
    code, listing, _ = invoke("runs", "--db", str(db), "--json")
    assert code == 0
    entries = json.loads(listing)
    assert [entry["arm"] for entry in entries] == [
        f"{run['variant']} coupling={run['coupling']}" for run in runs.values()]
    for entry in entries:  # the full stored config, as JSON
        config = entry["config"]
        assert (config["variant"], config["seed"], config["generations"]) == (
            entry["variant"], entry["seed"], 4)
        assert config["parameters"]["domain"]["coupling"] == runs[entry["run_id"]]["coupling"]
        assert config["parameters"]["cem"] == Parameters().to_dict()["cem"]
        assert config["evaluation_episodes"] == 5 and "settings" not in entry
    # one coupling selected: nothing differs, the variant alone
    code, markdown, _ = invoke("runs", "--db", str(db), "--markdown", "--where", "coupling=2")
    assert [row.split(" | ")[1] for row in markdown.splitlines()[2:]] == [
        variant for variant in VARIANTS for _ in range(2)]


def test_a_replay_title_names_the_arm(sweep, tmp_path: Path) -> None:
    db, _, runs = sweep
    run_id = _run_of(runs, "bidi_ens_td_lambda", 2, 0)  # coupling 2: the method's domain
    out = tmp_path / "replay.json"
    code, stdout, stderr = invoke("replay", str(run_id), "--db", str(db), "--out", str(out))
    assert code == 0, stderr
    title = (f"run {run_id} (bidi_ens_td_lambda coupling=2, seed 0), generation 3, the best "
             "of the 2 stored (the latest of 2 tied)")  # generations 0 and 3 both logged 0
    assert stdout.startswith(f"wrote {out}: {title}, G = ")
    assert json.loads(out.read_text())["title"] == title
    code, stdout, _ = invoke("replay", str(run_id), "--db", str(db), "--out", str(out),
                             "--final")
    assert code == 0 and (f"run {run_id} (bidi_ens_td_lambda coupling=2, seed 0), final "
                          "distributions, sample seed 0") in stdout


def test_compare_pairs_the_sweeps_arms_across_couplings_seed_by_seed(sweep) -> None:
    db, _, runs = sweep
    code, out, stderr = invoke("compare", "--db", str(db), "--where", "coupling=1",
                               "--baseline-where", "domain.coupling=2", "--json")
    assert code == 0, stderr
    rows = json.loads(out)
    assert [(row["label"], row["baseline_label"]) for row in rows] == [
        (f"{variant} coupling=1", f"{variant} coupling=2") for variant in VARIANTS]
    for row, variant in zip(rows, VARIANTS, strict=True):
        assert row["run_ids"] == [_run_of(runs, variant, 1, seed) for seed in (0, 1)]
        assert row["baseline_run_ids"] == [_run_of(runs, variant, 2, seed) for seed in (0, 1)]
        differences = [runs[ours]["score"] - runs[theirs]["score"]
                       for ours, theirs in zip(row["run_ids"], row["baseline_run_ids"],
                                               strict=True)]
        assert row["difference_mean"] == pytest.approx(sum(differences) / 2)
        assert row["difference_ci95"] == pytest.approx(
            T_1 * abs(differences[0] - differences[1]) / 2)
        assert row["parameters"]["domain"]["coupling"] == 1
        assert row["baseline_parameters"]["domain"]["coupling"] == 2


@pytest.mark.parametrize("arguments", [
    ("--variant", "sarsa_td_lambda", "--baseline-variant", "sarsa_td_lambda"),
    ("--where", "coupling=2", "--baseline-where", "coupling=2"),
    ("--baseline-db", "{db}"),
    ("--baseline-db", "{db}", "--where", "coupling=1", "--variant", "bidi_ens_td_lambda"),
])
def test_a_group_compared_with_itself_is_refused_in_one_line(sweep, arguments) -> None:
    db, _, _ = sweep
    code, out, stderr = invoke("compare", "--db", str(db),
                               *[part.format(db=db) for part in arguments])
    assert code == 2 and out == ""
    [line] = stderr.splitlines()
    assert line.startswith("error: the two sides select the same runs"), line
    assert "--baseline-where KEY=VALUE" in line


# -- numbers by hand, on a database the store writes ---------------------------------------------

def population(size: int, coupling: int = 2) -> Parameters:
    """A population of ``size`` with its linked reinserted count (3 * size // 4)."""
    return Parameters(cem=CemParameters(population=size, reinserted=3 * size // 4),
                      domain=DomainParameters(coupling=coupling))


#: (variant, population, coupling) -> the constant score of seeds 0, 1, 2
SCORES = {
    ("stepwise", 30, 2): (4.0, 6.0, 5.0), ("stepwise", 50, 2): (1.0, 2.0, 4.0),
    ("no_critic", 30, 2): (2.0, 2.0, 2.0), ("no_critic", 50, 2): (3.0, 1.0, 2.0),
    ("stepwise", 30, 3): (10.0, 10.0, 10.0), ("stepwise", 50, 3): (20.0, 20.0, 21.0),
}


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("study") / "study.db"
    db = open_database(path)
    store = ResultsStore(db, "e" + uuid.uuid4().hex[:10])
    store.create_experiment("test", "0", "host")
    configs = [(RunConfig(variant, seed, 0, 5, parameters=population(size, coupling)), score)
               for (variant, size, coupling), scores in SCORES.items()
               for seed, score in enumerate(scores)]
    ids = store.create_runs(((config, "published") for config, _ in configs), "0")
    for run_id, (_, score) in zip(ids, configs, strict=True):
        for generation in range(5):
            store.add_generation(run_id, GenerationRecord(
                generation, score, None, 0.0, 0.0, 0.0, 0.0, None, None, 0.0), generation + 1)
        store.set_status(run_id, "completed")
    store.flush()
    db.close()
    return path


def test_baseline_where_pairs_each_arm_with_the_same_arm_at_the_other_value(study) -> None:
    code, out, stderr = invoke("compare", "--db", str(study), "--where", "cem.population=30",
                               "--baseline-where", "population=50", "--json")
    assert code == 0, stderr
    rows = {row["label"]: row for row in json.loads(out)}
    # Table 1 order (stepwise before no_critic), then coupling; the reinserted count goes with
    # the population it is linked to, and the coupling must match
    assert list(rows) == ["stepwise coupling=2 population=30 reinserted=22",
                          "stepwise coupling=3 population=30 reinserted=22",
                          "no_critic coupling=2 population=30 reinserted=22"]
    assert [row["baseline_label"] for row in rows.values()] == [
        "stepwise coupling=2 population=50 reinserted=37",
        "stepwise coupling=3 population=50 reinserted=37",
        "no_critic coupling=2 population=50 reinserted=37"]
    # stepwise, coupling 2: differences 3, 4, 1; mean 8/3, SD sqrt(7/3), SE sqrt(7/9)
    row = rows["stepwise coupling=2 population=30 reinserted=22"]
    assert row["seeds"] == [0, 1, 2] and (row["higher"], row["lower"]) == (3, 0)
    assert row["difference_mean"] == pytest.approx(8 / 3)
    assert row["difference_ci95"] == pytest.approx(T_2 * (7 / 9) ** 0.5)
    assert (row["mean"], row["baseline_mean"]) == (5.0, pytest.approx(7 / 3))
    # no_critic: differences -1, 1, 0; mean 0, SD 1
    row = rows["no_critic coupling=2 population=30 reinserted=22"]
    assert row["difference_mean"] == 0.0 and (row["higher"], row["lower"]) == (1, 1)
    assert row["difference_ci95"] == pytest.approx(T_2 / 3 ** 0.5)
    # stepwise, coupling 3: -10, -10, -11
    row = rows["stepwise coupling=3 population=30 reinserted=22"]
    assert row["difference_mean"] == pytest.approx(-31 / 3) and row["lower"] == 3
    code, out, _ = invoke("compare", "--db", str(study), "--where", "cem.population=30",
                          "--baseline-where", "population=50", "--markdown")
    assert code == 0
    assert ("| `stepwise coupling=2 population=30 reinserted=22` (published) | `stepwise "
            "coupling=2 population=50 reinserted=37` (published) | 3 | 5.00 | 2.33 | 2.67 ± "
            "3.79 | 3 / 0 |") in out


def test_baseline_where_combines_with_the_variants_and_the_where(study) -> None:
    code, out, _ = invoke("compare", "--db", str(study), "--variant", "stepwise",
                          "--baseline-variant", "no_critic", "--where", "population=30",
                          "--where", "coupling=2", "--baseline-where", "population=50",
                          "--json")
    assert code == 0
    [row] = json.loads(out)
    # stepwise at 30 (4, 6, 5) against no_critic at 50 (3, 1, 2): 1, 5, 3
    assert (row["label"], row["baseline_label"]) == (
        "stepwise population=30 reinserted=22", "no_critic population=50 reinserted=37")
    assert row["difference_mean"] == pytest.approx(3.0)
    assert row["difference_ci95"] == pytest.approx(T_2 * 2 / 3 ** 0.5)
    # without --where, every other population against 50: population 50 itself is left out
    code, out, _ = invoke("compare", "--db", str(study), "--baseline-where", "population=50",
                          "--json")
    assert code == 0
    assert [row["label"] for row in json.loads(out)] == [
        "stepwise coupling=2 population=30 reinserted=22",
        "stepwise coupling=3 population=30 reinserted=22",
        "no_critic coupling=2 population=30 reinserted=22"]
    # a value no run has: nothing to pair (exit 1), and a typo names the nearest key
    code, _, stderr = invoke("compare", "--db", str(study), "--baseline-where", "population=40")
    assert code == 1 and "no runs to pair" in stderr
    done = runner.invoke(app, ["compare", "--db", str(study), "--baseline-where", "popul=50"])
    assert done.exit_code == 2 and "did you mean" in done.output
    assert "--baseline-where" in " ".join(done.output.replace("│", " ").split())


def test_a_selection_compared_with_itself_is_refused_by_the_function_too(study) -> None:
    from bfc.coordinator.results.compare import SelfComparisonError, compare_rows
    from bfc.coordinator.store.reads import open_read_only

    reader = open_read_only(study)
    with pytest.raises(SelfComparisonError):
        compare_rows(reader, variant="stepwise", baseline_variant="stepwise")
    with pytest.raises(SelfComparisonError):  # 50 against 50 is every run with itself
        compare_rows(reader, where={"cem.population": 50},
                     baseline_where={"cem.population": 50})
    with pytest.raises(SelfComparisonError):  # the filters differ, the runs do not
        compare_rows(reader, baseline_where={"generations": 5})
    reader.close()


# -- status: a real coordinator, asked over Zenoh ------------------------------------------------

@pytest.mark.integration
def test_status_names_each_run_by_its_arm(tmp_path: Path) -> None:
    """A coordinator serving the grid with no worker (it computes nothing), asked by
    ``bfc-coordinator status`` until it answers."""
    import time

    from bfc.coordinator.app.commands import app as coordinator_app

    config = tmp_path / "study.toml"
    config.write_text(GRID)
    port = free_port()
    log = tmp_path / "coordinator.log"
    coordinator = start_coordinator(tmp_path / "s.db", port, "--config", str(config),
                                    "--workers", "0", log=log)
    try:
        until = time.monotonic() + 180
        while True:
            assert coordinator.poll() is None, log.read_text()
            done = CliRunner().invoke(coordinator_app, [
                "status", "--connect", f"tcp/127.0.0.1:{port}", "--timeout", "2"])
            if done.exit_code == 0 or time.monotonic() > until:
                break
            time.sleep(1)
        assert done.exit_code == 0, (done.output, log.read_text())
        runs = [line.strip() for line in done.stdout.splitlines() if line.startswith("  run ")]
        expected = [f"{variant} coupling={coupling} seed {seed}, 0/4"
                    for coupling in (1, 2) for variant in VARIANTS for seed in (0, 1)]
        assert [line.split(": ", 1)[1] for line in runs] == expected
        listing = CliRunner().invoke(coordinator_app, [
            "status", "--connect", f"tcp/127.0.0.1:{port}", "--timeout", "2", "--json"])
        [body] = json.loads(listing.stdout)
        assert [run["arm"] for run in body["runs"]] == [
            line.rsplit(" seed ", 1)[0] for line in expected]
    finally:
        coordinator.kill()
        coordinator.wait(10)
