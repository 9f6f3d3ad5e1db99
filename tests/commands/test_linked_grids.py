"""Grids with linked values, derived values and impossible combinations (issue 21;
coordinator/app/experiment_grid.py, combinations.py, experiment_file.py; README "Your own
experiments"; docs/method.md §7).

- ``"cem.population,cem.reinserted" = [[30, 22], [50, 37]]`` and ``[[grid.zip]]`` tables are
  each one factor of the product, beside the plain lists;
- ``cem.reinserted`` is 3 * cem.population // 4 (docs/method.md §2.4) unless it is given
  anywhere; ``cem.elites`` is not derived (§2.2 fixes it at 25);
- every bad grid, and every impossible combination, is one ``error:`` line with exit code 2
  that names the fix (and the grid point), through ``bfc-coordinator start`` (typer's
  CliRunner on its app, as tests/commands/test_experiment_file.py does; in a process of its
  own for the issue's own example and the population study).

The expected numbers are worked by hand: 3 * 30 // 4 = 90 // 4 = 22, 3 * 50 // 4 = 37,
3 * 40 // 4 = 30, 3 * 61 // 4 = 183 // 4 = 45, and the defaults' share of elites 25 * 20 // 50 = 10.
"""

from __future__ import annotations

import json
import sqlite3
import tomllib
import uuid
from pathlib import Path

import pytest

from bfc.common.parameters import DEFAULT_CEM, DERIVED, Parameters, reinserted_for
from bfc.coordinator.app import limits
from bfc.coordinator.app.experiment_file import configs_of, read_file, resolved, to_toml
from bfc.coordinator.app.plan import plan_runs
from bfc.coordinator.store.results_store import ResultsStore, open_database
from tests.commands.test_experiment_file import start
from tests.support.processes import run_coordinator

ROOT = Path(__file__).resolve().parents[2]
STUDY = ROOT / "deploy" / "examples" / "population-study.toml"
TWO = 'variant = ["bidi_ens_td_lambda", "sarsa_td_lambda"]\nruns = 2\ngenerations = 40\n'
LINKED = TWO + '[grid]\n"cem.population,cem.reinserted" = [[30, 22], [50, 37]]\n'
ZIPPED = TWO + ('[[grid.zip]]\n"cem.population" = 30\n"cem.reinserted" = 22\n'
                '[[grid.zip]]\n"cem.population" = 50\n"cem.reinserted" = 37\n')


def write(tmp_path: Path, text: str, name: str = "study") -> Path:
    """The experiment file ``name`` (with .toml added) in ``tmp_path``, holding ``text``."""
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


def runs_of(path: Path | None, *assignments: str, explicit: dict | None = None):
    settings, grid = resolved(path, list(assignments), explicit or {})
    return settings, grid, configs_of(settings, grid)


def keys_of(configs) -> list[tuple]:
    return [(c.parameters.cem.population, c.parameters.cem.reinserted, c.variant, c.seed)
            for c in configs]


#: the runs of LINKED and ZIPPED, in grid order: the point, then the variant, then the seed
EXPECTED = [(population, reinserted, variant, seed)
            for population, reinserted in ((30, 22), (50, 37))
            for variant in ("bidi_ens_td_lambda", "sarsa_td_lambda") for seed in (0, 1)]


def test_a_linked_key_and_zip_tables_make_the_same_points_and_runs(tmp_path: Path) -> None:
    _, linked_grid, linked = runs_of(write(tmp_path, LINKED))
    _, zipped_grid, zipped = runs_of(write(tmp_path, ZIPPED, "zipped"))
    assert linked_grid == zipped_grid == {"cem.population,cem.reinserted": [[30, 22], [50, 37]]}
    assert keys_of(linked) == keys_of(zipped) == EXPECTED
    assert linked == zipped
    assert all(c.generations == 40 and c.parameters.cem.elites == 25 for c in linked)


def test_links_and_lists_multiply_as_factors(tmp_path: Path) -> None:
    path = write(tmp_path, 'variant = "stepwise"\n[domain]\nrovers = 3\n[grid]\n'
                 '"domain.coupling" = [1, 3]\n'
                 '"cem.population, cem.reinserted" = [[30, 22], [50, 37]]\n'  # spaces: fine
                 '[[grid.zip]]\n"generations" = 10\n"cem.kl_weight" = 1\n'
                 '[[grid.zip]]\n"generations" = 20\n"cem.kl_weight" = 5\n')
    settings, grid, configs = runs_of(path)
    assert list(grid) == ["domain.coupling", "cem.population,cem.reinserted",
                          "generations,cem.kl_weight"]
    assert grid["generations,cem.kl_weight"] == [[10, 1.0], [20, 5.0]]  # stored as floats
    assert limits.size(settings, grid).runs == len(configs) == 2 * 2 * 2
    assert [(c.parameters.domain.coupling, c.parameters.cem.population,
             c.parameters.cem.reinserted, c.generations, c.parameters.cem.kl_weight)
            for c in configs] == [
        (coupling, population, reinserted, generations, weight)
        for coupling in (1, 3) for population, reinserted in ((30, 22), (50, 37))
        for generations, weight in ((10, 1.0), (20, 5.0))]


def test_variants_and_seeds_may_be_linked_and_are_counted(tmp_path: Path) -> None:
    path = write(tmp_path, 'runs = 2\n[grid]\n"variant,seed" = [["stepwise", 0], '
                 '["all", 100]]\n"domain.pois" = [3, 5]\n')
    settings, grid, configs = runs_of(path)
    size = limits.size(settings, grid)
    assert (size.points, size.variants, size.seeds) == (2, 1 + 11, 2)
    assert len(configs) == size.runs == 48
    assert {c.seed for c in configs if c.variant == "stepwise"} == {0, 1, 100, 101}
    assert {c.seed for c in configs if c.variant == "no_critic"} == {100, 101}


def test_a_population_alone_derives_its_reinserted_count() -> None:
    settings, _, configs = runs_of(None, "cem.population=30", explicit={"variant": "stepwise"})
    assert settings["cem.reinserted"] == 22 and "cem.reinserted" in settings.derived
    assert configs[0].parameters.cem.reinserted == 22
    assert configs[0].parameters.cem.elites == 25  # not derived: the method fixes it (§2.2)


def test_a_swept_population_derives_the_count_at_each_point(tmp_path: Path) -> None:
    path = write(tmp_path, TWO + '[grid]\n"cem.population" = [30, 50]\n')
    _, grid, configs = runs_of(path)
    assert grid == {"cem.population,cem.reinserted": [[30, 22], [50, 37]]}
    assert configs == runs_of(write(tmp_path, LINKED, "linked"))[2]  # the same runs
    _, _, zipped = runs_of(write(tmp_path, TWO + '[[grid.zip]]\n"cem.population" = 40\n'
                                 '[[grid.zip]]\n"cem.population" = 61\n', "zip"))
    assert [(c.parameters.cem.population, c.parameters.cem.reinserted)
            for c in zipped[::4]] == [(40, 30), (61, 45)]


@pytest.mark.parametrize("text, assignments, expected", [
    (TWO + '[cem]\nreinserted = 20\n[grid]\n"cem.population" = [30, 50]\n', (),
     [(30, 20), (50, 20)]),
    (TWO + '[grid]\n"cem.population" = [30, 50]\n', ("cem.reinserted=10",),
     [(30, 10), (50, 10)]),
    (TWO + '[cem]\npopulation = 30\n[grid]\n"cem.reinserted" = [5, 30]\n', (),
     [(30, 5), (30, 30)]),
    (TWO + '[cem]\npopulation = 30\nreinserted = 37\n', ("cem.population=40",), [(40, 37)]),
])
def test_a_given_reinserted_count_is_never_derived(tmp_path: Path, text: str, assignments,
                                                    expected: list[tuple]) -> None:
    settings, _, configs = runs_of(write(tmp_path, text), *assignments)
    assert sorted({(c.parameters.cem.population, c.parameters.cem.reinserted)
                   for c in configs}) == expected
    assert "cem.reinserted" not in settings.derived


def test_the_default_configuration_is_the_papers_unchanged() -> None:
    assert (DEFAULT_CEM.population, DEFAULT_CEM.elites, DEFAULT_CEM.reinserted) == (50, 25, 37)
    assert reinserted_for(DEFAULT_CEM.population) == DEFAULT_CEM.reinserted
    assert [field.key for field in DERIVED] == ["cem.reinserted"]
    settings, grid, configs = runs_of(None, explicit={"variant": ["bidi_ens_td_lambda"]})
    assert grid == {} and configs[0].parameters == Parameters()
    assert settings["cem.reinserted"] == 37


def test_every_run_stores_the_derived_count(tmp_path: Path) -> None:
    settings, grid = resolved(write(tmp_path, TWO + '[grid]\n"cem.population" = [30, 50]\n'),
                              [], {})
    store = ResultsStore(open_database(tmp_path / "r.db"), "e" + uuid.uuid4().hex[:10])
    store.create_experiment("test", "0", "host")
    plan_runs(store, lambda: None, configs_of(settings, grid), False, "0", True)
    store.flush()
    with sqlite3.connect(tmp_path / "r.db") as connection:
        stored = [json.loads(row[0])["parameters"]["cem"] for row in connection.execute(
            "select config from runs order by id")]
    assert [(cem["population"], cem["reinserted"], cem["elites"]) for cem in stored] == [
        (30, 22, 25)] * 4 + [(50, 37, 25)] * 4


def test_print_config_shows_the_derived_values_and_reads_back(tmp_path: Path) -> None:
    path = write(tmp_path, TWO + '[[grid.zip]]\ncem.population = 30\n'  # dotted, unquoted
                 '[[grid.zip]]\ncem.population = 50\n')
    done = start(tmp_path, "--config", str(path), "--print-config")
    assert done.exit_code == 0, done.output
    note = ("  # derived, as it is set nowhere: cem.reinserted = 3 * cem.population // 4 "
            "(docs/method.md §2.4)")
    lines = done.stdout.splitlines()
    assert lines[1] == "# 8 runs: 2 grid points x 2 variants x 2 seeds"
    assert "reinserted = 37" + note in lines
    assert lines[-1] == '"cem.population,cem.reinserted" = [[30, 22], [50, 37]]' + note
    printed = write(tmp_path, done.stdout, "printed")
    assert tomllib.loads(done.stdout)["grid"] == read_file(printed)[1]
    assert runs_of(printed)[2] == runs_of(path)[2]
    again = start(tmp_path, "--config", str(printed), "--print-config")
    assert note not in again.stdout  # written out, the values are given: none is derived
    alone = start(tmp_path, "--variant", "stepwise", "--set", "cem.population=30",
                  "--print-config")
    assert "reinserted = 22" + note in alone.stdout.splitlines()
    settings, grid, _ = runs_of(path)
    assert to_toml(dict(settings), grid).count("derived") == 0  # a plain dict: no notes


PRODUCT = TWO + '[cem]\nreinserted = 37\n[grid]\n"cem.population" = [30, 50]\n'


@pytest.mark.parametrize("text, arguments, message", [
    # the brief's case: a reinserted count given, a population swept
    (PRODUCT, (), 'grid point cem.population=30: cem.reinserted (37) must be at most '
     'cem.population (30); set cem.reinserted (or leave it unset: 3 * cem.population // 4), '
     'or link them in the grid: "cem.population,cem.reinserted" = [[30, 22], [50, 37]]'),
    (TWO + '[grid]\n"cem.population" = [20, 50]\n', (), 'grid point cem.population=20: '
     'cem.elites (25) must be at most cem.population (20); set cem.elites, or link them in '
     'the grid: "cem.population,cem.elites" = [[20, 10], [50, 25]]'),
    (TWO + '[grid]\n"cem.population" = [30, 50]\n"cem.reinserted" = [22, 37]\n', (),
     'grid point cem.population=30, cem.reinserted=37: cem.reinserted (37) must be at most '
     'cem.population (30); sweep cem.reinserted in a link with cem.population, not in its own '
     'list: "cem.population,cem.reinserted" = [[30, 22], [50, 37]]'),
    (TWO + '[grid]\n"cem.population,cem.reinserted" = [[30, 40], [50, 37]]\n', (),
     'grid point cem.population=30, cem.reinserted=40: cem.reinserted (40) must be at most '
     'cem.population (30); give this point of the [grid]\'s "cem.population,cem.reinserted" '
     'a cem.reinserted of at most 30, e.g. 22'),
    (TWO + '[grid]\n"cem.reinserted" = [10, 60]\n', (), 'grid point cem.reinserted=60: '
     'cem.reinserted (60) must be at most cem.population (50); sweep cem.reinserted in [grid] '
     '"cem.reinserted" up to 50 only'),
    (TWO, ("--set", "cem.population=30", "--set", "cem.reinserted=37"),
     'cem.reinserted (37) must be at most cem.population (30); set cem.reinserted to at most '
     '30, or leave it unset: 3 * cem.population // 4 = 22 (docs/method.md §2.4)'),
    (TWO + '[domain]\ncoupling = 3\n[grid]\n"domain.rovers" = [2, 4]\n', (),
     'grid point domain.rovers=2: domain.coupling (3) must be at most domain.rovers (2); set '
     'domain.coupling, or link them in the grid: "domain.rovers,domain.coupling" = '
     '[[2, 2], [4, 3]]'),
], ids=["given-vs-swept", "elites", "two-lists", "in-a-link", "swept-alone", "no-grid",
        "coupling"])
def test_an_impossible_combination_is_refused_with_its_fix(tmp_path: Path, text: str,
                                                            arguments, message: str) -> None:
    done = start(tmp_path, "--config", str(write(tmp_path, text)), *arguments)
    assert (done.exit_code, done.stderr) == (2, f"error: {message}\n")
    assert not (tmp_path / "r.db").exists()


LINK = '[grid]\n"cem.population,cem.reinserted" = '


@pytest.mark.parametrize("text, arguments, message", [
    (TWO + '[grid]\n"cem.populaton,cem.reinserted" = [[30, 22]]\n', (),
     "unknown key 'cem.populaton' in [grid] \"cem.populaton,cem.reinserted\"; did you mean "
     "'cem.population'?"),
    (TWO + '[[grid.zip]]\n"cem.reinsrted" = 22\n', (),
     "unknown key 'cem.reinsrted' in [[grid.zip]]; did you mean 'cem.reinserted'?"),
    (TWO + '[grid]\n"cem.population,service.db" = [[30, "a.db"]]\n', (),
     "[grid] cannot sweep 'service.db'; it sweeps the experiment's keys and the parameters"),
    (TWO + LINK + '[[30, 22], [50]]\n', (),
     '[grid] "cem.population,cem.reinserted" point 2 is [50] (1 value); each point is a list '
     'of 2 values, one per key: cem.population, cem.reinserted'),
    (TWO + LINK + '[[30, 22, 1]]\n', (),
     '[grid] "cem.population,cem.reinserted" point 1 is [30, 22, 1] (3 values); each point is '
     'a list of 2 values, one per key: cem.population, cem.reinserted'),
    (TWO + LINK + '[30, 50]\n', (),
     '[grid] "cem.population,cem.reinserted" point 1 is 30 (not a list); each point is a list '
     'of 2 values, one per key: cem.population, cem.reinserted'),
    (TWO + LINK + '[]\n', (),
     '[grid] "cem.population,cem.reinserted" must be a non-empty list of points, each a list '
     'of 2 values (cem.population, cem.reinserted), e.g. [[30, 22], [50, 37]]; got []'),
    (TWO + LINK + '[[30, 22], [50, "37"]]\n', (),
     "[grid] \"cem.population,cem.reinserted\" point 2: cem.reinserted must be an integer, "
     "got '37'"),
    (TWO + '[[grid.zip]]\n"cem.population" = 30\n[[grid.zip]]\n"cem.population" = 5.5\n', (),
     "[[grid.zip]] table 2: cem.population must be an integer, got 5.5"),
    (TWO + '[grid]\n"cem.population" = [30, 50]\n' + LINK[7:] + '[[30, 22]]\n', (),
     '[grid] sweeps cem.population twice, in [grid] "cem.population" and in [grid] '
     '"cem.population,cem.reinserted"; sweep each key once: in one list, one link or the '
     '[[grid.zip]] tables'),
    (LINKED + '[[grid.zip]]\n"cem.reinserted" = 22\n', (),
     '[grid] sweeps cem.reinserted twice, in [grid] "cem.population,cem.reinserted" and in '
     '[[grid.zip]]; sweep each key once: in one list, one link or the [[grid.zip]] tables'),
    (TWO + '[grid]\n"cem.population,cem.population" = [[30, 30]]\n', (),
     '[grid] "cem.population,cem.population" names cem.population twice; name each key once'),
    (TWO + '[[grid.zip]]\n"cem.population" = 30\n"cem.reinserted" = 22\n'
     '[[grid.zip]]\n"cem.population" = 50\n', (),
     "[[grid.zip]] table 2 names cem.population, table 1 names cem.population, "
     "cem.reinserted; every table must name the same keys"),
    (TWO + '[grid.zip]\n"cem.population" = 30\n', (),
     '[grid] zip must be an array of tables, one per linked point: [[grid.zip]] then '
     '"cem.population" = 30 and "cem.reinserted" = 22, and again for each point'),
    # --set of part of a link, and an option of part of a link
    (LINKED, ("--set", "cem.population=30"),
     '--set cem.population cannot replace part of the linked [grid] values '
     '"cem.population,cem.reinserted"; give --set cem.reinserted=VALUE too, to replace the '
     'whole link, or change the link in the file'),
    (ZIPPED, ("--set", "cem.reinserted=20"),
     '--set cem.reinserted cannot replace part of the linked [grid] values '
     '"cem.population,cem.reinserted"; give --set cem.population=VALUE too, to replace the '
     'whole link, or change the link in the file'),
    (TWO + '[grid]\n"generations,cem.population" = [[10, 30], [20, 50]]\n',
     ("--generations", "5"),
     '--generations cannot replace part of the linked [grid] values '
     '"generations,cem.population"; give --set cem.population=VALUE too, to replace the whole '
     'link, or change the link in the file'),
    (TWO + '[grid]\n"variant,seed" = [["stepwise", 0]]\n"seed,domain.pois" = [[5, 2]]\n', (),
     '[grid] sweeps seed twice, in [grid] "variant,seed" and in [grid] "seed,domain.pois"; '
     'sweep each key once: in one list, one link or the [[grid.zip]] tables'),
    (TWO + f'[grid]\n"seed,domain.pois" = [[0, 2], [{2**63 - 1}, 3]]\n', (),
     f"the [grid]'s largest seed + runs - 1 must be below 2^63 = {2**63} (seeds are stored "
     f"as signed 64-bit integers): seed {2**63 - 1} with 2 runs reaches {2**63}; lower the "
     "seed or the runs"),
], ids=["unknown-in-link", "unknown-in-zip", "unsweepable", "short-tuple", "long-tuple",
        "not-a-tuple", "empty-link", "type-in-link", "type-in-zip", "list-and-link",
        "link-and-zip", "twice-in-a-link", "zip-keys-differ", "zip-not-array",
        "set-part-of-link", "set-part-of-zip", "option-part-of-link", "seed-twice",
        "linked-seed-too-large"])
def test_a_bad_grid_is_one_line_naming_the_fix(tmp_path: Path, text: str, arguments,
                                               message: str) -> None:
    done = start(tmp_path, "--config", str(write(tmp_path, text)), *arguments)
    assert (done.exit_code, done.stderr) == (2, f"error: {message}\n")
    assert not (tmp_path / "r.db").exists()


def test_set_of_every_key_of_a_link_replaces_the_whole_link(tmp_path: Path) -> None:
    settings, grid, configs = runs_of(write(tmp_path, LINKED), "cem.population=30",
                                      "cem.reinserted=22")
    assert grid == {} and keys_of(configs) == [c for c in EXPECTED if c[0] == 30]
    _, grid, configs = runs_of(write(tmp_path, TWO + '[grid]\n"cem.population" = [30, 50]\n'),
                               "cem.population=30")  # a plain sweep: replaced, then derived
    assert grid == {} and {c.parameters.cem.reinserted for c in configs} == {22}


@pytest.mark.integration  # the installed command, in a process of its own
def test_the_command_in_its_own_process_refuses_the_briefs_example(tmp_path: Path) -> None:
    done = run_coordinator(tmp_path / "r.db", "--config", str(write(tmp_path, PRODUCT)),
                           timeout=120)
    assert done.returncode == 2, done.stderr
    assert done.stderr.splitlines()[-1] == (
        'error: grid point cem.population=30: cem.reinserted (37) must be at most '
        'cem.population (30); set cem.reinserted (or leave it unset: 3 * cem.population // '
        '4), or link them in the grid: "cem.population,cem.reinserted" = [[30, 22], [50, 37]]')
    assert not (tmp_path / "r.db").exists()


@pytest.mark.integration
def test_the_population_study_is_the_linked_grid_it_says(tmp_path: Path) -> None:
    done = run_coordinator(tmp_path / "r.db", "--config", str(STUDY), "--print-config",
                           timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines()[1] == "# 20 runs: 2 grid points x 2 variants x 5 seeds"
    body = tomllib.loads(STUDY.read_text())
    assert body["service"]["db"] == "population-study.db"
    settings, grid, configs = runs_of(STUDY)
    assert grid == {"cem.population,cem.reinserted": [[30, 22], [50, 37]]}
    assert sorted({(c.variant, c.parameters.cem.population, c.parameters.cem.reinserted,
                    c.generations, c.evaluation_episodes) for c in configs}) == [
        (variant, population, reinserted, 2000, 20)
        for variant in ("bidi_ens_td_lambda", "sarsa_td_lambda")
        for population, reinserted in ((30, 22), (50, 37))]
    assert sorted({c.seed for c in configs}) == [0, 1, 2, 3, 4] and len(configs) == 20
    # the derived form of the same study makes the same runs
    alone = write(tmp_path, STUDY.read_text().replace(
        '"cem.population,cem.reinserted" = [[30, 22], [50, 37]]', '"cem.population" = [30, 50]'))
    assert runs_of(alone)[2] == configs
