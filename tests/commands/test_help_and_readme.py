"""Every command has help text and is mentioned in the README (as sqlite-utils' test_docs)."""

from __future__ import annotations

from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from bfc.coordinator.app.commands import app as coordinator_app
from bfc.coordinator.critics.variant_lists import VariantListError, parse_variants
from bfc.coordinator.results.cli import app as results_app
from bfc.workers.cli import app as worker_app

README = (Path(__file__).resolve().parents[2] / "README.md").read_text()
COMMANDS = [("bfc-coordinator", coordinator_app, name) for name in ("start", "resume", "status")]
COMMANDS += [("bfc-results", results_app, name) for name in ("runs", "generations", "table",
                                                             "compare", "curves")]
COMMANDS += [("bfc-results", results_app, name) for name in ("report", "serve", "replay",
                                                             "rebuild-db", "diff")]


@pytest.mark.parametrize("program, app, command", COMMANDS)
def test_command_has_help_and_is_documented(program: str, app: typer.Typer, command: str) -> None:
    result = CliRunner().invoke(app, [command, "--help"])
    assert result.exit_code == 0
    registered = {info.name or info.callback.__name__ for info in app.registered_commands}
    assert command in registered
    info = next(i for i in app.registered_commands if (i.name or i.callback.__name__) == command)
    assert (info.callback.__doc__ or "").strip(), f"{program} {command} has no docstring"
    assert f"{program} {command}" in README, f"README does not mention `{program} {command}`"


def test_worker_help_lists_its_options() -> None:
    result = CliRunner().invoke(worker_app, ["--help"])
    assert result.exit_code == 0
    for option in ("--connect", "--procs", "--experiment", "--stay", "--idle-exit"):
        assert option in result.output
    assert "bfc-worker --connect" in README


def test_variant_lists_and_all() -> None:
    assert parse_variants(["all"])[0] == "bidi_ens_td_lambda" and len(parse_variants(["all"])) == 11
    assert "trajwise_kalman" not in parse_variants(["all"])  # all = the paper's Table 1 rows
    extended = parse_variants(["extended"])
    assert extended[:11] == parse_variants(["all"]) and extended[11:] == ["trajwise_kalman"]
    assert parse_variants(["trajwise_kalman,all"])[0] == "trajwise_kalman"
    assert parse_variants(["stepwise,no_critic", "stepwise"]) == ["stepwise", "no_critic"]
    with pytest.raises(VariantListError, match="valid variants"):
        parse_variants(["stepwise,bogus"])


@pytest.mark.integration  # asks git for the commit
def test_code_version_names_the_release_and_the_commit(tmp_path: Path, monkeypatch) -> None:
    import re
    import subprocess

    from bfc.common.version import CHECKOUT, code_version

    version = code_version()
    inside_checkout = subprocess.run(
        ["git", "-C", str(CHECKOUT), "rev-parse", "HEAD"], capture_output=True
    ).returncode == 0
    if inside_checkout:
        assert re.fullmatch(r"[\w.]+\+g[0-9a-f]{4,40}(\.dirty)?", version), version
    else:
        assert "+g" not in version

    def no_git(*args, **kwargs):
        raise FileNotFoundError("git")

    monkeypatch.setattr(subprocess, "run", no_git)
    assert "+g" not in code_version()
