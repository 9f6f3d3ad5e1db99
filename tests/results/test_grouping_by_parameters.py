"""bfc-results on databases of runs with non-default parameters: grouping by what differs,
the labels, the paper column only for the paper's configuration, --where and its errors."""

from __future__ import annotations

import json
import uuid
from pathlib import Path

from typer.testing import CliRunner

from bfc.common.parameters import DomainParameters, Parameters
from bfc.coordinator.results.cli import app
from bfc.coordinator.results.compare import compare_rows
from bfc.coordinator.results.curves import curve_data
from bfc.coordinator.results.grouping import parse_where, short_name
from bfc.coordinator.results.table import is_paper_configuration, table_rows
from bfc.coordinator.run_records import GenerationRecord, RunConfig
from bfc.coordinator.store.reads import open_read_only
from bfc.coordinator.store.results_store import ResultsStore, open_database

runner = CliRunner()
VARIANTS = ("bidi_ens_td_lambda", "no_critic")


def coupling(value: int) -> Parameters:
    return Parameters(domain=DomainParameters(coupling=value))


def make_database(path: Path, runs: list[tuple[RunConfig, float]], legacy: bool = False
                  ) -> None:
    """One completed run per (config, constant score), 5 generations stored of those planned.
    ``legacy``: the configs are stored without "parameters", as before they were part of it."""
    db = open_database(path)
    store = ResultsStore(db, "e" + uuid.uuid4().hex[:10])
    store.create_experiment("test", "0", "host")
    names = {0: "published", 1: "corrected"}
    ids = store.create_runs(((config, names[config.sensing]) for config, _ in runs), "0")
    for run_id, (_, score) in zip(ids, runs, strict=True):
        for generation in range(5):
            store.add_generation(run_id, GenerationRecord(
                generation, score, None, 0.0, 0.0, 0.0, 0.0, None, None, 0.0), generation + 1)
        store.set_status(run_id, "completed")
    store.flush()
    if legacy:
        for row in list(db.query("select id, config from runs")):
            config = json.loads(row["config"])
            config.pop("parameters")
            db.execute("update runs set config = ? where id = ?",
                       [json.dumps(config, sort_keys=True), row["id"]])
        db.conn.commit()
    db.close()


def grid_runs(generations: int = 6000) -> list[tuple[RunConfig, float]]:
    """coupling 1, 2, 3 x two variants x 2 seeds; score = coupling * 10 + seed (+ 100 for
    no_critic)."""
    return [(RunConfig(variant, seed, 0, generations, parameters=coupling(value)),
             100.0 * index + 10.0 * value + seed)
            for index, variant in enumerate(VARIANTS) for value in (3, 1, 2)
            for seed in (0, 1)]


def plain(output: str) -> str:
    """The words of a usage error, without its box."""
    return " ".join(output.replace("│", " ").split())


def invoke(*arguments: str) -> tuple[int, str, str]:
    done = runner.invoke(app, list(arguments))
    return done.exit_code, done.stdout, done.stderr


def default_runs() -> list[tuple[RunConfig, float]]:
    return [(RunConfig("bidi_ens_td_lambda", 0, 0, 6000), 5.0),
            (RunConfig("bidi_ens_td_lambda", 1, 0, 6000), 5.5),
            (RunConfig("no_critic", 0, 0, 300), 1.0),
            (RunConfig("trajwise_kalman", 0, 0, 6000), 2.0)]


#: ``bfc-results table --markdown`` of :func:`default_runs`, from the code before grouping
#: by parameters (commit 752386f)
BEFORE_MARKDOWN = (
    '| variant | paper row | sensing | generations | runs | converged (± 95'
    ' % t) | final evaluation (± 95 % t) | paper (± 1.96 SE) | overlap (our'
    's ± 1.96 SE) |\n'
    '|---|---|---|---:|---:|---:|---:|---:|:---:|\n'
    '| `bidi_ens_td_lambda` | Bidirectional Ensemble TD(lambda) | published'
    ' | 6000 | 2 | 5.25 ± 3.18 | - | 5.20 ± 0.23 | yes (5.25 ± 0.49) |\n'
    '| `no_critic` | No Fitness Critic | published | 300 | 1 | 1.00 | - | ('
    "not the paper's config) | - |\n"
    '\n'
    'Not in the paper:\n'
    '\n'
    '| variant | sensing | generations | runs | converged (± 95 % t) | fina'
    'l evaluation (± 95 % t) |\n'
    '|---|---|---:|---:|---:|---:|\n'
    '| `trajwise_kalman` | published | 6000 | 1 | 2.00 | - |\n'
)
#: the keys the table's JSON rows gained
NEW_KEYS = {"label", "parameters", "common_parameters"}


def test_rows_are_grouped_and_labelled_by_the_parameters_that_differ(tmp_path: Path) -> None:
    path = tmp_path / "grid.db"
    make_database(path, grid_runs())
    rows = table_rows(open_read_only(path))
    assert [row["label"] for row in rows] == [
        "bidi_ens_td_lambda coupling=1", "bidi_ens_td_lambda coupling=2",
        "bidi_ens_td_lambda coupling=3", "no_critic coupling=1", "no_critic coupling=2",
        "no_critic coupling=3"]  # Table 1 order, then by the differing value
    assert [row["converged_mean"] for row in rows] == [10.5, 20.5, 30.5, 110.5, 120.5, 130.5]
    assert all(row["runs"] == 2 and row["seeds"] == [0, 1] for row in rows)
    assert [row["parameters"]["domain"]["coupling"] for row in rows] == [1, 2, 3] * 2
    assert rows[0]["parameters"]["cem"] == Parameters().to_dict()["cem"]
    # the paper's figure only beside the default parameters (coupling 2)
    paper = [row["label"] for row in rows if row["paper_configuration"]]
    assert paper == ["bidi_ens_td_lambda coupling=2", "no_critic coupling=2"]
    for row in rows:
        assert (row["paper_mean"] is not None) == row["paper_configuration"]
        assert (row["agrees_with_paper"] is not None) == row["paper_configuration"]
    code, out, _ = invoke("table", "--db", str(path), "--markdown")
    assert code == 0
    assert ("| `bidi_ens_td_lambda coupling=3` | Bidirectional Ensemble TD(lambda) | published "
            "| 6000 | 2 | 30.50 ± 6.35 | - | (not the paper's config) | - |") in out
    assert "| `no_critic coupling=2` | No Fitness Critic | published | 6000 | 2 " in out
    assert "0.90 ± 0.08" in out  # the paper's no_critic figure, on the coupling=2 row


def test_the_paper_configuration_needs_the_default_parameters() -> None:
    assert is_paper_configuration(6000, "published")
    assert is_paper_configuration(6000, "published", Parameters())
    assert is_paper_configuration(6000, "published", Parameters().to_dict())
    assert not is_paper_configuration(6000, "published", coupling(3))
    assert not is_paper_configuration(6000, "corrected", Parameters())
    assert not is_paper_configuration(300, "published", Parameters())


def test_where_selects_runs_and_a_typo_names_the_nearest_key(tmp_path: Path) -> None:
    path = tmp_path / "grid.db"
    make_database(path, grid_runs())
    for key in ("domain.coupling", "coupling"):
        code, out, _ = invoke("table", "--db", str(path), "--json", "--where", f"{key}=3")
        assert code == 0
        rows = json.loads(out)
        # one coupling left: equal across the selection, so not in the labels
        assert [row["label"] for row in rows] == ["bidi_ens_td_lambda", "no_critic"]
        assert [row["converged_mean"] for row in rows] == [30.5, 130.5]
        assert not any(row["paper_configuration"] for row in rows)
        assert rows[0]["common_parameters"] == "coupling=3"
    code, out, _ = invoke("table", "--db", str(path), "--where", "coupling=3",
                          "--where", "sensing=corrected")
    assert code == 1  # nothing matches both
    code, out, _ = invoke("table", "--db", str(path), "--where", "coupling=3")
    assert code == 0 and "every run coupling=3" in out
    done = runner.invoke(app, ["table", "--db", str(path), "--where", "domain.coupl=3"])
    assert done.exit_code == 2
    assert "did you mean 'domain.coupling'?" in plain(done.output)
    done = runner.invoke(app, ["table", "--db", str(path), "--where", "coupling=three"])
    assert done.exit_code == 2 and "takes an integer" in plain(done.output)
    assert parse_where(["cem.kl_weight=5", "sensing=corrected", "generations=300"]) == {
        "cem.kl_weight": 5.0, "sensing": "corrected", "generations": 300}
    for bad in ("coupling", "=3", "coupling="):
        try:
            parse_where([bad])
        except ValueError as error:
            assert "KEY=VALUE" in str(error)
        else:
            raise AssertionError(f"{bad!r} was accepted")


def test_short_names_are_the_field_names_when_unambiguous() -> None:
    assert short_name("domain.coupling") == "coupling"
    assert short_name("critic.lambda_constant") == "lambda_constant"
    assert short_name("sensing") == "sensing"


def test_curves_and_compare_use_the_same_groups_and_labels(tmp_path: Path) -> None:
    path = tmp_path / "grid.db"
    make_database(path, grid_runs(generations=20))
    reader = open_read_only(path)
    curves, _ = curve_data(reader, window=2)
    assert [curve.label for curve in curves] == [
        f"{variant} coupling={value}, n=2" for variant in VARIANTS for value in (1, 2, 3)]
    assert [curve.default_parameters for curve in curves] == [False, True, False] * 2
    curves, _ = curve_data(reader, window=2, where={"domain.coupling": 1})
    assert [curve.label for curve in curves] == [f"{variant}, n=2" for variant in VARIANTS]
    rows = compare_rows(reader, variant="no_critic", baseline_variant="bidi_ens_td_lambda")
    assert [(row["label"], row["baseline_label"]) for row in rows] == [
        (f"no_critic coupling={value}", f"bidi_ens_td_lambda coupling={value}")
        for value in (1, 2, 3)]
    assert all(row["pairs"] == 2 and row["difference_mean"] == 100.0 for row in rows)
    assert rows[0]["parameters"]["domain"]["coupling"] == 1
    code, out, _ = invoke("compare", "--db", str(path), "--variant", "no_critic",
                          "--baseline-variant", "bidi_ens_td_lambda", "--markdown",
                          "--where", "coupling=2")
    assert code == 0
    assert "| `no_critic` (published) | `bidi_ens_td_lambda` (published) | 2 |" in out
    png = tmp_path / "curves.png"
    code, out, _ = invoke("curves", "--db", str(path), "--out", str(png), "--where",
                          "domain.coupling=3", "--paper")
    assert code == 0 and "(2 curves)" in out and png.stat().st_size > 0


def test_sensing_and_generations_differing_are_labelled_too(tmp_path: Path) -> None:
    path = tmp_path / "modes.db"
    make_database(path, [(RunConfig("stepwise", 0, 0, 20), 1.0),
                         (RunConfig("stepwise", 0, 1, 20), 2.0),
                         (RunConfig("stepwise", 0, 1, 40, parameters=coupling(3)), 3.0)])
    reader = open_read_only(path)
    curves, _ = curve_data(reader, window=2)
    assert [curve.label for curve in curves] == [
        "stepwise sensing=corrected generations=20 coupling=2, n=1",
        "stepwise sensing=corrected generations=40 coupling=3, n=1",
        "stepwise sensing=published generations=20 coupling=2, n=1"]
    # the table has sensing and generations columns: its labels name the parameters only
    rows = table_rows(reader)
    assert [(row["label"], row["sensing"], row["generations"]) for row in rows] == [
        ("stepwise coupling=2", "corrected", 20), ("stepwise coupling=3", "corrected", 40),
        ("stepwise coupling=2", "published", 20)]


def test_default_and_legacy_databases_give_the_same_output_as_before(tmp_path: Path) -> None:
    outputs = {}
    for name, legacy in (("stored", False), ("legacy", True)):
        path = tmp_path / name / "results.db"
        path.parent.mkdir()
        make_database(path, default_runs(), legacy)
        code, markdown, _ = invoke("table", "--db", str(path), "--markdown")
        assert code == 0 and markdown == BEFORE_MARKDOWN
        code, text, _ = invoke("table", "--db", str(path))
        code, listing, _ = invoke("table", "--db", str(path), "--json")
        rows = json.loads(listing)
        assert [row["label"] for row in rows] == [row["variant"] for row in rows]
        assert all(row["parameters"] == Parameters().to_dict() for row in rows)
        assert [row["paper_configuration"] for row in rows] == [True, False, True]
        outputs[name] = (text.replace(str(path), "DB"),
                         [{key: value for key, value in row.items() if key not in NEW_KEYS}
                          for row in rows])
        curves, _ = curve_data(open_read_only(path), window=2, variants=["bidi_ens_td_lambda"])
        assert [curve.label for curve in curves] == ["bidi_ens_td_lambda, n=2"]
    assert outputs["stored"] == outputs["legacy"]  # same length of path, same wrapping


def test_a_replay_of_another_domain_is_refused_in_one_line(tmp_path: Path) -> None:
    import pytest

    from bfc.coordinator.results.replay import ReplayError, replay_generation

    path = tmp_path / "r.db"
    make_database(path, [(RunConfig("stepwise", 0, 0, 10, parameters=coupling(3)), 1.0)])
    with pytest.raises(ReplayError, match="another domain.*coupling 3"):
        replay_generation(open_read_only(path), 1, None)


def test_runs_of_the_default_parameters_are_listed_by_variant_alone(tmp_path: Path) -> None:
    """Nothing differs but the variant and the generations (a column of its own): the listing
    is as before the arms, and each run's arm is its variant, stored or legacy config."""
    for name, legacy in (("stored", False), ("legacy", True)):
        path = tmp_path / name / "results.db"
        path.parent.mkdir()
        make_database(path, default_runs(), legacy)
        code, markdown, _ = invoke("runs", "--db", str(path), "--markdown")
        assert code == 0
        assert markdown.splitlines()[2:] == [
            "| 1 | bidi_ens_td_lambda | 0 | published | completed | 5/6000 | 5.000 |",
            "| 2 | bidi_ens_td_lambda | 1 | published | completed | 5/6000 | 5.500 |",
            "| 3 | no_critic | 0 | published | completed | 5/300 | 1.000 |",
            "| 4 | trajwise_kalman | 0 | published | completed | 5/6000 | 2.000 |"]
        code, listing, _ = invoke("runs", "--db", str(path), "--json")
        rows = json.loads(listing)
        # the generations differ (6000 and 300): the arm, which has no column, says so
        assert [row["arm"] for row in rows] == [
            "bidi_ens_td_lambda generations=6000", "bidi_ens_td_lambda generations=6000",
            "no_critic generations=300", "trajwise_kalman generations=6000"]
        assert ("parameters" in rows[0]["config"]) == (not legacy)
        code, listing, _ = invoke("runs", "--db", str(path), "--json", "--where",
                                  "generations=6000")
        # the arm names a run among the database's runs, whatever --where lists
        assert [row["arm"] for row in json.loads(listing)] == [
            "bidi_ens_td_lambda generations=6000", "bidi_ens_td_lambda generations=6000",
            "trajwise_kalman generations=6000"]
