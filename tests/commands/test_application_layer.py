"""The application layer (coordinator/app/) sits on top: nothing below imports it, so the
workers and the results reader import no command-line code of the coordinator; and the
options that start, resume and join share are the same options in each."""

from __future__ import annotations

import typer

from bfc.coordinator.app.command_options import ALL
from bfc.coordinator.app.commands import app
from tests.test_structure import _imports, _modules

APPLICATION = "bfc.coordinator.app"


def _importers_of_the_application(prefixes: tuple[str, ...]) -> list[str]:
    found = []
    for name, path in _modules().items():
        if name == APPLICATION or name.startswith(APPLICATION + ".") or not name.startswith(
                prefixes):
            continue
        found += [f"{name} imports {target}" for target in _imports(name, path, False)
                  if target == APPLICATION or target.startswith(APPLICATION + ".")]
    return found


def test_nothing_below_the_application_layer_imports_it() -> None:
    assert _importers_of_the_application(("bfc.",)) == []


def test_workers_and_the_results_reader_import_no_command_line_of_the_coordinator() -> None:
    assert _importers_of_the_application(("bfc.workers", "bfc.coordinator.results")) == []
    for name, path in _modules().items():
        if name.startswith(("bfc.workers", "bfc.coordinator.results")):
            assert "bfc.coordinator.cli" not in _imports(name, path, False), name


def test_start_resume_and_join_share_each_option_they_have() -> None:
    commands = typer.main.get_command(app).commands
    declared = {}
    for command in ("start", "resume", "join"):
        for parameter in commands[command].params:
            if parameter.name in ALL:
                help_text = parameter.help
                if command == "join" and parameter.name == "zenoh_config":  # join has no --listen
                    help_text = help_text.replace("--connect", "--listen")
                seen = (parameter.opts, help_text, parameter.default)
                assert declared.setdefault(parameter.name, seen) == seen, parameter.name
    assert set(declared) == set(ALL)
    join = {parameter.name for parameter in commands["join"].params}
    assert {"listen", "db", "procs", "worker_processes"}.isdisjoint(join)
