"""Studies that decide their seeds, end to end (issue 23; docs/method.md §9): a real
coordinator over real Zenoh and a real SQLite file, from an experiment file's [decide] table.

The runs are short (coupling 1, so that scores differ within 40 generations) and the rounds
small; what matters is the scheduling: which runs a study makes, the decisions it records,
and that both depend only on the runs' scores (never on workers or on a resume).
"""

from __future__ import annotations

import json
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bfc.coordinator.results.decisions import StudyDesign, study_state
from bfc.coordinator.results.grouping import selected_runs
from bfc.coordinator.store.reads import open_read_only
from tests.commands.test_experiment_file import start
from tests.support.processes import coordinator_command, environment, free_port, run_coordinator

STUDY = """\
variant = ["stepwise", "no_critic", "sarsa_td_lambda"]
generations = 40
evaluation_episodes = 4

[domain]
coupling = 1

[decide]
baseline = "stepwise"
effect_size = 4.0
start_seeds = 2
add_seeds = 2
max_seeds = 6
"""


def write(tmp_path: Path, text: str = STUDY) -> Path:
    path = tmp_path / "study.toml"
    path.write_text(text)
    return path


def study_runs(db: Path) -> list[tuple[str, int, str]]:
    connection = sqlite3.connect(db)
    try:
        return connection.execute(
            "select variant, seed, status from runs order by variant, seed").fetchall()
    finally:
        connection.close()


def decision_rows(db: Path) -> list[tuple]:
    connection = sqlite3.connect(db)
    try:
        return connection.execute(
            "select arm, baseline, seeds, mean, lower, upper, state from decisions "
            "order by arm, baseline, seeds").fetchall()
    finally:
        connection.close()


def recomputed(db: Path) -> list:
    """The study's comparisons, as the results commands compute them from the runs."""
    reader = open_read_only(db)
    try:
        (body,) = reader.study_designs().values()
        return study_state(selected_runs(reader), StudyDesign.from_json(body))
    finally:
        reader.close()


@pytest.mark.parametrize(("text", "words"), [
    (STUDY + "\n" + "", None),
    ("runs = 4\n" + STUDY, "runs cannot be given with [decide]"),
    (STUDY.replace('baseline = "stepwise"', 'baseline = "trajwise"'),
     "'trajwise' is neither a variant of the study"),
    (STUDY.replace("effect_size = 4.0", "alpha = 1.5"), "decide: alpha"),
    (STUDY.replace("start_seeds = 2", "start_seeds = 1"), "start_seeds at least 2"),
    (STUDY.replace("max_seeds = 6", "max_seed = 6"), "unknown key 'decide.max_seed'"),
])
def test_a_bad_decide_table_is_refused_in_one_line_and_creates_nothing(
        tmp_path: Path, text: str, words: str | None) -> None:
    done = start(tmp_path, "--config", str(write(tmp_path, text)), "--print-config")
    if words is None:  # the good one prints a runnable file with [decide] and no runs
        assert done.exit_code == 0, done.stderr
        assert "[decide]" in done.stdout and "\nruns =" not in done.stdout
        again = start(tmp_path, "--config", str(write(tmp_path, done.stdout)),
                      "--print-config")

        def values(text: str) -> list[str]:  # (derived values' comments and the port go)
            return [line.split("  # derived")[0] for line in text.splitlines()
                    if not line.startswith("listen =")]

        assert again.exit_code == 0 and values(again.stdout) == values(done.stdout)
        return
    assert done.exit_code == 2
    (line,) = done.stderr.strip().splitlines()
    assert line.startswith("error: ") and words in line, line
    assert not (tmp_path / "r.db").exists()


@pytest.mark.integration
def test_a_study_adds_seeds_only_to_undecided_comparisons_and_records_each_round(
        tmp_path: Path) -> None:
    db = tmp_path / "study.db"
    done = run_coordinator(db, "--config", str(write(tmp_path)), timeout=600)
    assert done.returncode == 0, done.stderr
    study = recomputed(db)
    assert all(comparison.needs == 0 for comparison in study)  # decided or at the last round
    runs = study_runs(db)
    assert all(status == "completed" for _, _, status in runs)
    # each arm has exactly the seeds its comparisons needed: the rounds they reached
    reached: dict[str, int] = {}
    for comparison in study:
        for group in (comparison.arm, comparison.baseline):
            reached[group.variant] = max(reached.get(group.variant, 0), comparison.seeds)
    have: dict[str, int] = {}
    for variant, _seed, _status in runs:
        have[variant] = have.get(variant, 0) + 1
    assert have == reached
    # the database holds every round of every comparison, as computed from its runs
    expected = sorted(
        (c.arm.label, c.baseline.label, point.pairs, point.mean, point.as_json()["lower"],
         point.as_json()["upper"], point.state) for c in study for point in c.points)
    assert decision_rows(db) == expected
    assert {row[2] for row in expected} >= {2, 4}  # at least one comparison went on


@pytest.mark.integration
def test_a_study_makes_the_same_runs_and_decisions_with_other_workers_and_a_resume(
        tmp_path: Path) -> None:
    config = str(write(tmp_path))
    first, second = tmp_path / "one.db", tmp_path / "two.db"
    done = run_coordinator(first, "--config", config, "--workers", "1", timeout=600)
    assert done.returncode == 0, done.stderr
    # the second is stopped (Ctrl-C) once some runs are completed, then resumed
    port = free_port()
    process = subprocess.Popen(coordinator_command(second, port, "--config", config,
                                                   "--workers", "2"),
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                               env=environment(), stdin=subprocess.DEVNULL)
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and process.poll() is None:
        try:
            connection = sqlite3.connect(second, timeout=1)
            completed = connection.execute(
                "select count(*) from runs where status = 'completed'").fetchone()[0]
            connection.close()
        except sqlite3.Error:
            completed = 0
        if completed >= 4:
            break
        time.sleep(0.2)
    process.send_signal(signal.SIGINT)
    _, errors = process.communicate(timeout=120)
    assert process.returncode in (0, 130), errors
    resumed = subprocess.run(
        [sys.executable, "-m", "bfc.coordinator.app", "resume", "--db", str(second),
         "--listen", f"tcp/127.0.0.1:{free_port()}", "--quiet"],
        capture_output=True, text=True, timeout=600, env=environment(),
        stdin=subprocess.DEVNULL)
    assert resumed.returncode == 0 or "decided" in resumed.stderr, resumed.stderr
    assert study_runs(second) == study_runs(first)
    assert decision_rows(second) == decision_rows(first)
    table = subprocess.run(
        [sys.executable, "-m", "bfc.coordinator.results.cli", "table", "--db", str(second),
         "--sequences", "--json"], capture_output=True, text=True, timeout=120)
    assert table.returncode == 0, table.stderr
    body = json.loads(table.stdout)
    assert body["stored"] is True and len(body["comparisons"]) == 2


def test_status_and_progress_say_each_comparison_in_one_line() -> None:
    from bfc.coordinator.app.progress import study_line
    from bfc.coordinator.app.status_command import _decision_line

    decisions = [
        {"arm": "no_critic", "baseline": "stepwise", "state": "below", "seeds": 4,
         "text": "no_critic < stepwise", "needs": 0, "mean": -1.5, "lower": -2.1,
         "upper": -0.35},
        {"arm": "trajwise", "baseline": "stepwise", "state": "undecided", "seeds": 2,
         "text": "undecided", "needs": 4, "mean": 0.1, "lower": None, "upper": None},
    ]
    assert _decision_line(decisions[0]) == (
        "no_critic < stepwise at 4 seeds, anytime-valid 95 % interval [-2.10, -0.35]")
    assert _decision_line(decisions[1]) == (
        "trajwise against stepwise undecided at 2 seeds, running to 4 seeds")
    assert study_line(decisions) == (
        "study: 1 of 2 comparisons decided, 1 undecided (running to 4 seeds)")
    assert study_line([]) is None


@pytest.mark.integration  # (a Python process of its own)
def test_the_coordinator_commands_load_no_study_module_until_a_study_runs() -> None:
    """``join`` and ``start`` of a plain sweep must start as fast as before studies existed:
    the study's modules bring scipy.stats (about 1 s of imports), and a joined process that starts
    late finds the runs taken (tests/end_to_end/test_hostile_members.py)."""
    loaded = subprocess.run(
        [sys.executable, "-c", "import sys, bfc.coordinator.app.commands; "
         "print(sorted(name for name in sys.modules if name.startswith('scipy.stats') or "
         "name.endswith(('seed_decider', 'results.decisions', 'results.sequences'))))"],
        capture_output=True, text=True, timeout=120, env=environment())
    assert loaded.returncode == 0, loaded.stderr
    assert loaded.stdout.strip() == "[]"
