"""Every command's ``--help`` at 80 columns (issue 22): every option name and default whole,
no metavar on flags, square brackets shown, one short sentence per command in the command
lists, and an example at the end of each command's help."""

from __future__ import annotations

import contextlib
import functools
import io
import os
import re
from unittest import mock

import pytest
import typer

from bfc.coordinator.app.commands import app as coordinator_app
from bfc.coordinator.results.cli import app as results_app
from bfc.workers.cli import app as worker_app

WIDTH = 80
PROGRAMS = {"bfc-coordinator": coordinator_app, "bfc-results": results_app,
            "bfc-worker": worker_app}


def _commands() -> list[tuple[str, list[str], typer.core.TyperCommand]]:
    """(program, arguments before --help, click command) of every program and command."""
    found = []
    for program, app in PROGRAMS.items():
        top = typer.main.get_command(app)
        found.append((program, [], top))
        for name, command in getattr(top, "commands", {}).items():
            found.append((program, [name], command))
    return found


COMMANDS = _commands()
IDS = [" ".join([program, *words]) for program, words, _ in COMMANDS]


@functools.cache
def _help(program: str, words: tuple[str, ...]) -> str:
    """The help as an 80-column terminal shows it: click reads COLUMNS and leaves two columns
    free (typer's CliRunner would force 80 columns of text)."""
    out = io.StringIO()
    with mock.patch.dict(os.environ, {"COLUMNS": str(WIDTH)}), contextlib.redirect_stdout(out):
        with pytest.raises(SystemExit) as stopped:
            PROGRAMS[program]([*words, "--help"], prog_name=program)
    assert stopped.value.code in (0, None), out.getvalue()
    return out.getvalue()


def _options(command) -> list:
    """The options --help lists (typer's own click, not the click package: no isinstance)."""
    return [p for p in command.params if p.param_type_name == "option" and not p.hidden]


@pytest.mark.parametrize("program, words, command", COMMANDS, ids=IDS)
def test_options_and_defaults_whole_at_80_columns(program, words, command) -> None:
    text = _help(program, tuple(words))
    lines = text.splitlines()
    assert "…" not in text
    assert "..." not in text.split("Options:")[-1].split("Commands:")[0]
    assert "<bool>" not in text
    assert max(map(len, lines)) <= WIDTH
    ctx = typer.Context(command, info_name=program)
    for option in _options(command):
        for name in option.opts + option.secondary_opts:
            assert re.search(rf"(?<![\w-]){re.escape(name)}(?![\w-])", text), (name, text)
        if option.is_flag:  # a flag's line shows its names only, no metavar
            line = next(line for line in lines if line.lstrip().startswith(option.opts[0]))
            assert "<" not in line.strip().split("  ")[0], line
        record = option.get_help_record(ctx)
        shown = re.search(r"\[default: ([^;\]]+)", record[1] if record else "")
        if shown:  # the default's value whole on one line, not broken at a space or a hyphen
            whole = rf"\[default:\s+{re.escape(shown.group(1))}[;\]]"
            assert re.search(whole, text), (option.name, shown.group(1))


def test_square_brackets_are_shown() -> None:
    text = " ".join(_help("bfc-coordinator", ("start",)).split())
    for section in ("[domain]", "[cem]", "[critic]", "[service]", "[grid]"):
        assert section in text
    assert "[service] max_runs" in text


@pytest.mark.parametrize("program", ["bfc-coordinator", "bfc-results"])
def test_command_lists_give_one_whole_sentence(program: str) -> None:
    text = _help(program, ())
    listed = text.split("Commands:")[1].strip().splitlines()
    commands = typer.main.get_command(PROGRAMS[program]).commands
    assert len(listed) == len(commands)  # one line each
    for line in listed:
        name, summary = line.split(maxsplit=1)
        assert name in commands
        assert summary.endswith(".") and not summary.endswith("..."), line


#: the commands proper (bfc-worker's only command is the program itself)
RUNNABLE = [(c, i) for c, i in zip(COMMANDS, IDS, strict=True) if c[1] or c[0] == "bfc-worker"]


@pytest.mark.parametrize("program, words, command", [c for c, _ in RUNNABLE],
                         ids=[i for _, i in RUNNABLE])
def test_each_command_ends_with_an_example(program, words, command) -> None:
    lines = _help(program, tuple(words)).rstrip().splitlines()
    heading = max(i for i, line in enumerate(lines) if line in ("  Example:", "  Examples:"))
    examples = lines[heading + 1:]
    assert len(examples) == (1 if lines[heading] == "  Example:" else 2)
    for example in examples:
        assert example.startswith(f"    {' '.join([program, *words])} "), example
        assert len(example) <= WIDTH - 2


def test_join_names_only_options_it_has() -> None:
    text = _help("bfc-coordinator", ("join",))
    assert "--listen" not in text
    assert "--connect is applied on top" in " ".join(text.split())
