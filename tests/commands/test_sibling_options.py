"""Sibling ``bfc-results`` commands offer the same options where they can honour them
(issue 22): ``runs`` takes ``--where`` and ``--markdown`` as ``table`` does, ``report`` takes
``--where`` and ``--variant`` as ``curves`` does, and ``curves`` writes to a default ``--out``
as ``report`` does."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from bfc.coordinator.results.cli import app
from tests.results.test_grouping_by_parameters import grid_runs, make_database

runner = CliRunner()


def test_runs_takes_where_and_markdown(tmp_path: Path) -> None:
    path = tmp_path / "grid.db"
    make_database(path, grid_runs(generations=20))
    everything = json.loads(runner.invoke(app, ["runs", "--db", str(path), "--json"]).stdout)
    done = runner.invoke(app, ["runs", "--db", str(path), "--json", "--where", "coupling=3"])
    assert done.exit_code == 0
    selected = json.loads(done.stdout)
    assert len(everything) == 12 and len(selected) == 4
    assert {row["converged_score"] for row in selected} == {30.0, 31.0, 130.0, 131.0}
    assert all(row in everything for row in selected)  # the same rows, only fewer
    done = runner.invoke(app, ["runs", "--db", str(path), "--markdown", "--where",
                               "coupling=1", "--where", "variant=no_critic"])
    assert done.exit_code == 2  # variant is no setting --where knows
    done = runner.invoke(app, ["runs", "--db", str(path), "--markdown", "--where", "coupling=1"])
    assert done.exit_code == 0
    lines = done.stdout.splitlines()
    assert lines[0] == "| run | variant | seed | sensing | status | generations | converged |"
    assert len(lines) == 2 + 4
    assert "| bidi_ens_td_lambda | 0 | published | completed | 5/20 | 10.000 |" in lines[2]
    done = runner.invoke(app, ["runs", "--db", str(path), "--json", "--markdown"])
    assert done.exit_code == 2


def test_curves_writes_curves_png_by_default(tmp_path: Path, monkeypatch) -> None:
    make_database(tmp_path / "results.db", grid_runs(generations=20))
    monkeypatch.chdir(tmp_path)
    done = runner.invoke(app, ["curves", "--window", "2"])
    assert done.exit_code == 0, done.output
    assert (tmp_path / "curves.png").stat().st_size > 0


def test_report_takes_where(tmp_path: Path) -> None:
    path = tmp_path / "grid.db"
    make_database(path, grid_runs(generations=20))
    done = runner.invoke(app, ["report", "--db", str(path), "--out", str(tmp_path / "all.html")])
    assert done.exit_code == 0 and "6 arms" in done.stdout
    done = runner.invoke(app, ["report", "--db", str(path), "--out", str(tmp_path / "c2.html"),
                               "--where", "coupling=2"])
    assert done.exit_code == 0 and "2 arms" in done.stdout
    page = (tmp_path / "c2.html").read_text()
    assert "coupling=3" not in page and "coupling=1" not in page
    assert "domain.coupling = 3" not in page and "domain.coupling = 2" in page  # configs
    done = runner.invoke(app, ["report", "--db", str(path), "--where", "coupl=2"])
    assert done.exit_code == 2


def test_report_takes_variant(tmp_path: Path) -> None:
    path = tmp_path / "grid.db"
    make_database(path, grid_runs(generations=20))
    out = tmp_path / "one.html"
    done = runner.invoke(app, ["report", "--db", str(path), "--out", str(out),
                               "--variant", "no_critic", "--where", "coupling=1"])
    assert done.exit_code == 0 and "1 arm" in done.stdout
    assert "bidi_ens_td_lambda" not in out.read_text()
    done = runner.invoke(app, ["report", "--db", str(path), "--variant", "bogus"])
    assert done.exit_code == 2
