"""How the commands' log lines look: whole words in a terminal, every detail in a file.

In a terminal a log line is ``HH:MM:SS level message``, wrapped at the terminal's width at
spaces (a word is never split; a word longer than the line, a path say, gets a line of its
own), with the continuation lines indented under the message. Written to a file, a pipe or
journald, a line is the full record instead: date, milliseconds, level, the logger's name and
(for workers) the process id, one line per record, for grep.
"""

from __future__ import annotations

import logging
import os
import shutil
import sys
import textwrap
from typing import TextIO

#: the record's format when the stream is not a terminal
FILE_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"
WORKER_FILE_FORMAT = "%(asctime)s %(levelname)s %(name)s[%(process)d]: %(message)s"


class TerminalFormatter(logging.Formatter):
    """``14:02:11 INFO message``, wrapped at ``width`` columns at spaces."""

    def __init__(self, width: int | None = None) -> None:
        super().__init__("%(asctime)s %(levelname)s %(message)s", datefmt="%H:%M:%S")
        self.width = width

    def format(self, record: logging.LogRecord) -> str:
        text = super().format(record)
        width = self.width or shutil.get_terminal_size((100, 24)).columns
        indent = " " * min(len(self.formatTime(record, self.datefmt)) + len(record.levelname) + 2,
                           20)
        lines: list[str] = []
        for index, paragraph in enumerate(text.splitlines() or [""]):
            # a record's later lines (a traceback, say) are indented like its continuations
            lines += textwrap.wrap(paragraph, width=max(width - 1, 40),
                                   initial_indent=indent if index else "",
                                   subsequent_indent=indent, break_long_words=False,
                                   break_on_hyphens=False) or [""]
        return "\n".join(lines)


def _is_terminal(stream: TextIO) -> bool:
    try:
        return stream.isatty() and os.environ.get("TERM") != "dumb"
    except (AttributeError, ValueError):
        return False


def setup_logging(level: int, file_format: str = FILE_FORMAT,
                  stream: TextIO | None = None) -> None:
    """Log records at ``level`` and above to ``stream`` (stderr), in the terminal's or the
    file's form (the module's docstring)."""
    stream = stream or sys.stderr
    handler = logging.StreamHandler(stream)
    handler.setFormatter(TerminalFormatter() if _is_terminal(stream)
                         else logging.Formatter(file_format))
    logging.basicConfig(level=level, handlers=[handler])
