"""The ``bfc-coordinator`` entry point: says it is starting before the slow imports.

Importing numba and the kernels' modules takes seconds on a cold disk cache; without a word
the terminal looks hung. This module imports nothing heavy, prints one line (terminal only,
not with --quiet, --help or --version), then loads the commands (app/commands.py).
"""

from __future__ import annotations

import sys


def main() -> None:
    arguments = sys.argv[1:]
    if (
        arguments[:1] in (["start"], ["resume"])
        and sys.stderr.isatty()
        and not {"--quiet", "--help", "--version"} & set(arguments)
    ):
        print("bfc-coordinator: loading numba and the experiment's modules…", file=sys.stderr,
              flush=True)
    from bfc.coordinator.app.commands import main as commands_main  # after the line: slow

    commands_main()


if __name__ == "__main__":
    main()
