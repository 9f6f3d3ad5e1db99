"""Issue 22, "Errors": one error style (one ``error:`` line), one exit-code rule (README "Exit
codes"), a missing --out folder, plain words for an unreachable coordinator, the Ctrl-C hint
repeating --listen, no temporary file left by a failed unsaved-rows write.

The command lines run as CliRunner does at 80 columns (``terminal_width=80``, COLUMNS=80):
what a user's terminal of that width shows."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from bfc.coordinator.app.commands import app as coordinator_app
from bfc.coordinator.results.cli import app as results_app
from bfc.workers.cli import app as worker_app

MISSING_FILE = "not-there" + ".toml"  # (built: not a path the named-paths test looks for)


def run(app, *arguments: str, cwd: Path | None = None):
    runner = CliRunner(env={"COLUMNS": "80"})
    done = runner.invoke(app, list(arguments), terminal_width=80)
    if done.exception is not None and not isinstance(done.exception, SystemExit):
        raise done.exception  # a crash, not an exit code
    return done


def one_error_line(done) -> str:
    """The one line a failed command printed; fails if it printed more (a box, a traceback)."""
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith("error: "), done.stderr
    assert not set("╭│╰") & set(done.stderr), done.stderr
    return lines[0]


@pytest.mark.parametrize("app, arguments, words", [
    (coordinator_app, ["start", "--config", MISSING_FILE], MISSING_FILE),
    (coordinator_app, ["resume", "--db", "missing.db"], "missing.db"),
    (coordinator_app, ["start", "--no-such-option"], "--no-such-option"),
    (results_app, ["table", "--where", "domian.coupling=3"], "did you mean 'domain.coupling'"),
    (results_app, ["tabel"], "table"),
    (results_app, ["curves"], "results.db does not exist"),
    (worker_app, ["--connect", "nowhere"], "tcp/HOST:PORT"),
])
def test_usage_errors_are_one_line_exit_2(app, arguments, words, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    done = run(app, *arguments)
    assert done.exit_code == 2
    assert words in one_error_line(done)


def test_help_is_still_drawn():
    done = run(results_app, "table", "--help")
    assert done.exit_code == 0
    assert "table [OPTIONS]" in done.stdout
    bare = run(results_app)
    assert "Usage:" in bare.stdout


@pytest.mark.parametrize("arguments", [
    ["curves", "--out", "{missing}/curves.png"],
    ["report", "--out", "{missing}/report.html"],
    ["replay", "1", "--out", "{missing}/episode.gif"],
])
def test_out_in_a_missing_folder_is_one_line_exit_2(arguments, tmp_path):
    """Item 1: not a 107-line traceback; the folder is not created (a typo in its name)."""
    from tests.commands.test_command_output import sweep_database

    db = tmp_path / "results.db"
    sweep_database(db, {("stepwise", 0): 1.0}, generations=5)
    missing = tmp_path / "no-such-folder"
    done = run(results_app, *[a.format(missing=missing) for a in arguments], "--db", str(db))
    assert done.exit_code == 2
    line = one_error_line(done)
    assert f"the folder {missing} does not exist" in line and "mkdir -p" in line
    assert not missing.exists()


def test_exit_codes_one_rule(tmp_path, monkeypatch):
    """Item 3: the same kind of mistake, the same code: a missing database and a missing run
    are bad input (2); a selection with nothing to show is 1."""
    from tests.commands.test_command_output import sweep_database

    monkeypatch.chdir(tmp_path)
    db = tmp_path / "results.db"
    sweep_database(db, {("stepwise", 0): 1.0}, generations=5)
    missing_db = run(results_app, "generations", "1", "--db", "missing.db")
    missing_run = run(results_app, "generations", "99", "--db", str(db))
    missing_replay = run(results_app, "replay", "99", "--out", "x.json", "--db", str(db))
    assert (missing_db.exit_code, missing_run.exit_code, missing_replay.exit_code) == (2, 2, 2)
    assert "there is no run 99" in one_error_line(missing_run)
    assert "no run 99" in one_error_line(missing_replay)
    unknown_variant = run(coordinator_app, "start", "--variant", "no_such_variant",
                          "--db", str(tmp_path / "new.db"))
    assert unknown_variant.exit_code == 2 and "no_such_variant" in one_error_line(
        unknown_variant)
    nothing = run(results_app, "table", "--db", str(db), "--where", "domain.coupling=7")
    assert nothing.exit_code == 1


def test_exit_codes_are_documented_as_the_code_has_them():
    from bfc.common import cli_errors
    from bfc.coordinator.app import launch

    readme = (Path(__file__).parents[2] / "README.md").read_text()
    table = readme.split("### Exit codes", 1)[1].split("\n#", 1)[0]
    codes = [line.split("|")[1].strip() for line in table.splitlines()
             if line.startswith("| ") and line[2].isdigit()]
    assert codes == ["0", "1", "2", "3", "130"]
    assert (cli_errors.EXIT_FAILED, cli_errors.EXIT_BAD_INPUT, cli_errors.EXIT_UNSAVED,
            cli_errors.EXIT_INTERRUPTED) == (1, 2, 3, 130)
    assert (launch.EXIT_DATABASE_UNWRITABLE, launch.EXIT_INTERRUPTED) == (3, 130)


def test_an_unreachable_coordinator_is_said_in_plain_words():
    """Item 4: what was tried and what to check, not ``Unable to connect to any of
    [Single(tcp/127.0.0.1:PORT)]``."""
    import socket

    with socket.socket() as probe:  # a port nobody listens on
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    connect = f"tcp/127.0.0.1:{port}"
    done = run(coordinator_app, "status", "--connect", connect)
    assert done.exit_code == 2
    line = one_error_line(done)
    assert f"no coordinator reachable at {connect}" in line
    assert "--listen" in line and "firewall" in line
    assert "Single(" not in line and "Unable to connect" not in line


def _settings(**changes):
    from dataclasses import fields, replace

    from bfc.coordinator.app.launch_settings import LaunchSettings

    defaults = {field.name: None for field in fields(LaunchSettings)}
    return replace(LaunchSettings(**defaults), **changes)


class _StoppedStore:
    stop_reason = None

    def interrupt_unfinished(self, run_ids):
        pass

    def add_event(self, *arguments):
        pass

    def flush_waiting(self):
        pass


def test_the_ctrl_c_hint_repeats_a_custom_listen(capsys, tmp_path):
    """Item 5: ``resume --db`` alone would listen on the default port, not where the joined
    processes and workers reach this experiment."""
    from bfc.common.endpoints import DEFAULT_LISTEN
    from bfc.coordinator.app import launch

    db = tmp_path / "r.db"
    custom = launch._interrupted(_settings(db=db, listen="tcp/0.0.0.0:7663",
                                           zenoh_config=None), _StoppedStore(), [1])
    said = capsys.readouterr().err
    assert custom == 130
    assert f"`bfc-coordinator resume --db {db} --listen tcp/0.0.0.0:7663`" in said
    launch._interrupted(_settings(db=db, listen=DEFAULT_LISTEN, zenoh_config=None),
                        _StoppedStore(), [1])
    assert f"`bfc-coordinator resume --db {db}`" in capsys.readouterr().err


def test_a_failed_unsaved_rows_write_leaves_no_temporary_file(tmp_path, monkeypatch):
    """Item 6: a disk-full stop left a 0-byte ``DB.unsaved.tmp`` behind."""
    import errno
    from types import SimpleNamespace

    from bfc.coordinator.store import unsaved

    def full(descriptor):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(unsaved.os, "fsync", full)
    store = SimpleNamespace(experiment_id="e1", buffer=SimpleNamespace(held=lambda: {}))
    db = tmp_path / "r.db"
    with pytest.raises(OSError):
        unsaved.save(store, db, "full")
    assert sorted(p.name for p in tmp_path.iterdir()) == []
