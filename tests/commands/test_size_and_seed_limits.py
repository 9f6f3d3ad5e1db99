"""An experiment's size and seeds are checked before anything is built or created
(coordinator/app/limits.py): too many runs, or a seed outside [0, 2^63), is one ``error:`` line,
exit code 2 and no database file; ``--print-config`` counts the runs of a huge grid without
making them. In-process (typer's CliRunner): a refused start opens nothing."""

from __future__ import annotations

import time
import tomllib
from pathlib import Path

import pytest
from typer.testing import CliRunner

from bfc.coordinator.app import limits
from bfc.coordinator.app.commands import app
from bfc.coordinator.app.experiment_file import resolved

#: 150 x 150 x 134 = 3,015,000 grid points
HUGE_GRID = ("variant = \"stepwise\"\n[grid]\n"
             f"\"domain.steps\" = {list(range(1, 151))}\n"
             f"\"cem.population\" = {list(range(50, 200))}\n"
             f"\"evaluation_episodes\" = {list(range(1, 135))}\n")


def start(tmp_path: Path, *arguments: str):
    began = time.monotonic()
    result = CliRunner().invoke(app, ["start", "--db", str(tmp_path / "r.db"),
                                      "--listen", "tcp/127.0.0.1:9", "--quiet", *arguments])
    assert time.monotonic() - began < 20, "counted, not built: it must not take long"
    assert result.exception is None or isinstance(result.exception, SystemExit), result.output
    return result


def refused(tmp_path: Path, *arguments: str) -> str:
    """The one error line of a start that must be refused before creating anything."""
    result = start(tmp_path, *arguments)
    assert result.exit_code == 2, result.output
    [line] = result.stderr.splitlines()
    assert line.startswith("error: "), line
    assert not (tmp_path / "r.db").exists()
    return line


def test_a_billion_runs_are_refused_naming_the_count_and_the_option(tmp_path: Path) -> None:
    line = refused(tmp_path, "--variant", "no_critic", "--runs", "1000000000")
    assert line == ("error: the experiment would make 1,000,000,000 runs (1 variant x "
                    "1,000,000,000 seeds), more than the limit of 100,000; to allow it, give "
                    "--max-runs 1000000000 (or max_runs in the experiment file's [service] "
                    "table)")


def test_a_grid_of_three_million_points_is_refused_and_printed_with_its_count(
        tmp_path: Path) -> None:
    study = tmp_path / "huge.toml"
    study.write_text(HUGE_GRID)
    line = refused(tmp_path, "--config", str(study))
    assert "3,015,000 runs (3,015,000 grid points x 1 variant x 1 seed)" in line
    assert "--max-runs 3015000" in line
    printed = start(tmp_path, "--config", str(study), "--print-config")
    assert printed.exit_code == 0, printed.output
    second = printed.stdout.splitlines()[1]
    assert second.startswith("# 3,015,000 runs: 3,015,000 grid points") and "refuses" in second
    assert tomllib.loads(printed.stdout)["service"]["max_runs"] == limits.DEFAULT_MAX_RUNS
    assert not (tmp_path / "r.db").exists()


def test_max_runs_allows_more_from_the_option_or_the_file(tmp_path: Path) -> None:
    line = refused(tmp_path, "--variant", "all", "--runs", "10000")
    assert "110,000 runs (11 variants x 10,000 seeds)" in line
    allowed = start(tmp_path, "--variant", "all", "--runs", "10000", "--max-runs", "110000",
                    "--print-config")
    assert allowed.exit_code == 0, allowed.output
    assert allowed.stdout.splitlines()[1] == "# 110,000 runs: 11 variants x 10,000 seeds"
    assert "bogus" in refused(tmp_path, "--variant", "bogus", "--print-config")
    study = tmp_path / "study.toml"
    study.write_text('variant = "all"\nruns = 10\n[service]\nmax_runs = 100\n')
    assert "110 runs" in refused(tmp_path, "--config", str(study))
    study.write_text('variant = "all"\nruns = 10\n[service]\nmax_runs = 110\n')
    from_file = start(tmp_path, "--config", str(study), "--print-config")
    assert from_file.exit_code == 0 and "max_runs = 110" in from_file.stdout
    assert "over max_runs" not in from_file.stdout
    refused(tmp_path, "--config", str(study), "--max-runs", "100")  # the option wins
    assert "at least 1" in refused(tmp_path, "--variant", "stepwise", "--set",
                                   "service.max_runs=0")


def test_the_count_is_the_product_of_the_lists_times_the_variants_and_seeds() -> None:
    settings, grid = resolved(None, ["runs=3"], {"variant": ["stepwise"]})
    assert limits.size(settings, grid).runs == 3
    settings["variant"] = None
    grid = {"variant": ["all", "stepwise,no_critic", "extended"], "domain.coupling": [1, 2]}
    found = limits.size(settings, grid)
    assert (found.points, found.variants, found.seeds) == (2, 11 + 2 + 12, 3)


SEVEN = 2**63 - 1


@pytest.mark.parametrize("arguments, said", [
    (["--seed", "18446744073709551615"],
     "seed must be below 2^63 = 9223372036854775808 (seeds are stored as signed 64-bit "
     "integers), got 18446744073709551615"),
    (["--set", f"seed={2**64}"], f"seed must be below 2^63 = {2**63} (seeds are stored as "
     f"signed 64-bit integers), got {2**64}"),
    (["--seed", str(SEVEN), "--runs", "2"],
     f"seed + runs - 1 must be below 2^63 = {2**63} (seeds are stored as signed 64-bit "
     f"integers): seed {SEVEN} with 2 runs reaches {2**63}; lower the seed or the runs"),
    (["--set", "seed=-1"], "seed must be at least 0, got -1"),
])
def test_a_seed_outside_0_to_2_63_is_one_line_and_no_database(
        tmp_path: Path, arguments: list[str], said: str) -> None:
    assert refused(tmp_path, "--variant", "no_critic", *arguments) == f"error: {said}"


def test_a_grid_of_seeds_is_checked_too_and_the_largest_seed_is_allowed(tmp_path: Path
                                                                         ) -> None:
    study = tmp_path / "seeds.toml"
    study.write_text(f'variant = "no_critic"\nruns = 2\n[grid]\nseed = [0, {SEVEN}]\n')
    assert refused(tmp_path, "--config", str(study)).startswith(
        "error: the [grid]'s largest seed + runs - 1 must be below 2^63")
    study.write_text(f'variant = "no_critic"\n[grid]\nseed = [0, {SEVEN}]\n')
    printed = start(tmp_path, "--config", str(study), "--print-config")
    assert printed.exit_code == 0, printed.output
    assert not (tmp_path / "r.db").exists()
