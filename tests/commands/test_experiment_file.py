"""Experiment files, --set and grids (coordinator/app/experiment_file.py; issue 14): every key
checked before anything runs, one line per error, grids expanded as the product. Linked grid
values and derived values are tests/commands/test_linked_grids.py's.

``bfc-coordinator start`` runs in this process (typer's CliRunner on its app, what the console
script calls): what it prints, exits with and stores is the command's."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import pytest
from typer.testing import CliRunner

from bfc.common.parameters import Parameters
from bfc.coordinator.app.commands import app as coordinator_app
from bfc.coordinator.app.experiment_file import (
    ExperimentFileError,
    configs_of,
    read_file,
    resolved,
    to_toml,
)
from tests.support.processes import free_port, start_in_process


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "study.toml"
    path.write_text(text)
    return path


def runs_of(path: Path | None, *assignments: str, explicit: dict | None = None):
    settings, grid = resolved(path, list(assignments), explicit or {})
    return settings, grid, configs_of(settings, grid)


def test_a_grid_expands_to_the_product_times_the_seeds(tmp_path: Path) -> None:
    path = write(tmp_path, """
variant = "bidi_ens_td_lambda"
runs = 3
generations = 40
[domain]
rovers = 3
[grid]
"domain.coupling" = [1, 2, 3]
variant = ["bidi_ens_td_lambda", "sarsa_td_lambda"]
""")
    _, grid, configs = runs_of(path)
    assert list(grid) == ["domain.coupling", "variant"]
    assert len(configs) == 3 * 2 * 3
    seen = {(c.parameters.domain.coupling, c.variant, c.seed) for c in configs}
    assert seen == {(k, v, s) for k in (1, 2, 3) for v in ("bidi_ens_td_lambda",
                                                           "sarsa_td_lambda") for s in (0, 1, 2)}
    assert all(c.generations == 40 and c.parameters.domain.rovers == 3 for c in configs)


def test_set_wins_over_the_file_and_options_over_both(tmp_path: Path) -> None:
    path = write(tmp_path, 'variant = "stepwise"\ngenerations = 10\n[cem]\nelites = 20\n')
    settings, _, configs = runs_of(path, "cem.elites=10", "generations=20",
                                   explicit={"generations": 30})
    assert settings["cem.elites"] == 10 and configs[0].parameters.cem.elites == 10
    assert configs[0].generations == 30


def test_the_defaults_make_the_papers_configuration() -> None:
    _, _, configs = runs_of(None, explicit={"variant": ["bidi_ens_td_lambda"]})
    assert configs[0].parameters == Parameters() and configs[0].generations == 6000


def test_an_integer_for_a_float_parameter_is_the_same_run() -> None:
    _, _, first = runs_of(None, "cem.kl_weight=10", explicit={"variant": ["stepwise"]})
    _, _, second = runs_of(None, "cem.kl_weight=10.0", explicit={"variant": ["stepwise"]})
    assert first == second and isinstance(first[0].parameters.cem.kl_weight, float)


@pytest.mark.parametrize("text, assignments, message", [
    ('variant = "stepwise"\n[cem]\nelite = 10\n', (), "unknown key 'cem.elite'.*'cem.elites'"),
    ('variant = "stepwise"\n[domian]\nrovers = 3\n', (), "unknown key 'domian'.*'domain'"),
    ('variant = "stepwise"\ngenerashuns = 5\n', (), "did you mean 'generations'"),
    ('variant = "stepwise"\n', ("cem.elites=60",), r"cem.elites \(60\) must be at most cem.pop"),
    ('variant = "stepwise"\n', ("domain.coupling=5",), r"coupling \(5\) must be at most domain.r"),
    ('variant = "stepwise"\n', ("domain.grid_rows=1", "domain.grid_cols=1"), "1 x 1"),
    ('variant = "stepwise"\n', ("domain.rovers=three",), "rovers must be an integer"),
    ('variant = "stepwise"\n', ("runs=0",), "runs must be at least 1"),
    ('variant = "stepwise"\n', ("sensing=psychic",), "sensing must be one of"),
    ('variant = "stepwis"\n', (), "did you mean 'stepwise'"),
    ('variant = "stepwise"\n[grid]\n"cem.elites" = []\n', (), "non-empty list"),
    ('variant = "stepwise"\n[grid]\n"service.db" = ["a", "b"]\n', (), "cannot sweep"),
    ('variant = "stepwise"\n[grid]\n"domain.coupling" = [2, 9]\n', (), "at most domain.rovers"),
    ('variant = \n', (), "not valid TOML"),
    ('generations = 5\n', (), "no variant"),
    ('variant = "stepwise"\n', ("cem.elites",), "expected KEY=VALUE"),
])
def test_bad_files_and_values_are_refused_naming_the_key(tmp_path: Path, text: str,
                                                          assignments, message: str) -> None:
    with pytest.raises(ExperimentFileError, match=message) as caught:
        runs_of(write(tmp_path, text), *assignments)
    assert "\n" not in str(caught.value)


def test_the_printed_configuration_reads_back_as_the_same_experiment(tmp_path: Path) -> None:
    path = write(tmp_path, 'variant = ["stepwise", "trajwise"]\nruns = 2\n[critic]\n'
                 'process_noise = 0.01\n[grid]\n"domain.pois" = [2, 6]\n')
    settings, grid, configs = runs_of(path)
    printed = write(tmp_path, to_toml(settings, grid))
    flat, grid_again = read_file(printed)
    assert grid_again == grid
    assert runs_of(printed)[2] == configs


def start(tmp_path: Path, *arguments: str):
    """``bfc-coordinator start`` on ``tmp_path/r.db``, refused or printing before it serves."""
    done = CliRunner().invoke(coordinator_app, [
        "start", "--db", str(tmp_path / "r.db"), "--listen", f"tcp/127.0.0.1:{free_port()}",
        "--quiet", *arguments])
    if done.exception is not None and not isinstance(done.exception, SystemExit):
        raise done.exception  # a crash, not an exit code
    return done


def test_a_bad_value_creates_nothing_and_says_one_line(tmp_path: Path) -> None:
    done = start(tmp_path, "--variant", "stepwise", "--set", "cem.elites=60")
    assert done.exit_code == 2
    assert done.stderr.strip() == ("error: cem.elites (60) must be at most cem.population "
                                   "(50); set cem.elites to at most 50")
    assert not (tmp_path / "r.db").exists()


def test_print_config_prints_toml_and_runs_nothing(tmp_path: Path) -> None:
    done = start(tmp_path, "--variant", "stepwise", "--set", "domain.coupling=3",
                 "--print-config")
    assert done.exit_code == 0 and "coupling = 3" in done.stdout
    assert not (tmp_path / "r.db").exists()


@pytest.mark.integration  # git, for the code version it stores
@pytest.mark.slow
def test_a_grid_runs_and_every_run_stores_its_full_configuration(tmp_path: Path) -> None:
    path = write(tmp_path, """
variant = "sarsa_td_lambda"
generations = 4
evaluation_episodes = 2
[domain]
rovers = 3
grid_rows = 6
[service]
workers = 1
[grid]
"domain.coupling" = [1, 3]
""")
    code, stderr = start_in_process(tmp_path / "r.db", "--config", str(path))
    assert code == 0, stderr
    with sqlite3.connect(tmp_path / "r.db") as connection:
        stored = [json.loads(row[0]) for row in connection.execute(
            "select config from runs order by id")]
        rows = connection.execute("select count(*) from generations").fetchone()[0]
    assert [config["parameters"]["domain"]["coupling"] for config in stored] == [1, 3]
    assert all(config["parameters"]["domain"]["rovers"] == 3 for config in stored)
    assert set(stored[0]["parameters"]) == {"domain", "cem", "critic"}
    assert stored[0]["parameters"]["cem"] == Parameters().to_dict()["cem"]  # defaults too
    assert rows == 2 * 4


def test_a_configuration_whose_results_would_not_fit_a_message_is_refused() -> None:
    with pytest.raises(ExperimentFileError, match="MiB a result may be"):
        runs_of(None, "domain.rovers=12", "domain.steps=5000", "cem.population=200",
                "cem.elites=50", "cem.reinserted=100", explicit={"variant": ["stepwise"]})
    with pytest.raises(ExperimentFileError, match="at most 1023"):
        runs_of(None, "evaluation_episodes=5000", explicit={"variant": ["stepwise"]})
