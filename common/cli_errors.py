"""One error style for every bfc command line: ``error: ...`` on one line of stderr.

Typer draws click's usage errors (a bad option value, a missing file of ``exists=True``, an
unknown option or command) in a rich box of five or six lines; bfc's own errors are one
``error: ...`` line. :class:`OneLineGroup` and :class:`OneLineCommand` print click's errors
the same way, with click's exit code (2: bad input, README "Exit codes"); ``--help`` and a
bare command (its help) are untouched.
"""

from __future__ import annotations

import sys

import typer
from typer.core import TyperCommand, TyperGroup
from typer.core import _click as click  # typer's own click (0.29 vendors it): its exceptions


def error_line(error: click.ClickException) -> str:
    """The one line that says ``error`` (a usage error names where to look for help)."""
    line = f"error: {error.format_message()}"
    ctx = getattr(error, "ctx", None)
    if ctx is not None and not isinstance(error, click.exceptions.BadParameter):
        line += f" (see `{ctx.command_path} --help`)"
    return line


#: The exit codes of every bfc command (README "Exit codes"): 0 done (or nothing to do),
EXIT_FAILED = 1  # it ran and failed, or found nothing to show: a run failed, no runs matched
EXIT_BAD_INPUT = 2  # refused, nothing done: a bad option, or a named file/database/run/
#                     coordinator that is not there or cannot be used (also click's usage errors)
EXIT_UNSAVED = 3  # stopped with rows the database could not take (kept beside it, resume)
EXIT_INTERRUPTED = 130  # Ctrl-C or SIGTERM


class _OneLineErrors:
    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True,
             **extra):
        if not standalone_mode:
            return super().main(args=args, prog_name=prog_name, complete_var=complete_var,
                                standalone_mode=False, **extra)
        try:
            code = super().main(args=args, prog_name=prog_name, complete_var=complete_var,
                                standalone_mode=False, **extra)
        except click.exceptions.ClickException as error:
            if type(error).__name__ == "NoArgsIsHelpError":  # a bare command: its help
                click.echo(error.ctx.get_help())  # (click's plain layout: nobody printed it)
                sys.exit(error.exit_code)
            click.echo(error_line(error), err=True)
            sys.exit(error.exit_code)
        except typer.Abort:
            click.echo("error: aborted", err=True)
            sys.exit(1)
        sys.exit(code if isinstance(code, int) else 0)


class OneLineGroup(_OneLineErrors, TyperGroup):
    """A command group whose usage errors are one ``error:`` line."""


class OneLineCommand(_OneLineErrors, TyperCommand):
    """A single command whose usage errors are one ``error:`` line."""
