"""The code's version, stored with every experiment and run, and the ``--version`` option that
``bfc-coordinator``, ``bfc-worker`` and ``bfc-results`` share; and :func:`examples`, the
example lines that end each command's ``--help``."""

from __future__ import annotations

import subprocess
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Annotated

import typer

#: the checkout's root when running from one (common/ is one of its folders)
CHECKOUT = Path(__file__).resolve().parent.parent


def code_version() -> str:
    """The package version, plus the git commit when running from a checkout (``0.1.0+g1a2b3c4``,
    ``.dirty`` with uncommitted changes): stored with every experiment and run, so results can
    be traced to the code that made them."""
    try:
        release = version("bfc")
    except PackageNotFoundError:
        release = "unknown"
    try:
        commit = subprocess.run(
            ["git", "-C", str(CHECKOUT), "rev-parse", "--short", "HEAD"],
            capture_output=True, text=True, timeout=5, check=True,
        ).stdout.strip()
        changes = subprocess.run(
            ["git", "-C", str(CHECKOUT), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True, text=True, timeout=5, check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return release  # not a checkout, or no git: the release is all we know
    return f"{release}+g{commit}" + (".dirty" if changes else "")


def show_version(program: str):
    """The ``--version`` callback of ``program``: prints ``program VERSION`` and exits."""

    def show(value: bool) -> None:
        if value:
            typer.echo(f"{program} {code_version()}")
            raise typer.Exit(0)

    return show


def version_option(program: str):
    """The type of ``program``'s ``--version`` option (eager: it answers before any other)."""
    return Annotated[
        bool,
        typer.Option("--version", is_eager=True, callback=show_version(program),
                     help="Print the version (release and git commit) and exit."),
    ]


def examples(*lines: str) -> str:
    """A command's help epilog: its example command lines, shown as written (click does not
    rewrap a paragraph that starts with ``\\b``)."""
    heading = "Example:" if len(lines) == 1 else "Examples:"
    return "\b\n" + heading + "\n" + "\n".join(f"  {line}" for line in lines)
