"""Log lines in an 80-column terminal never break inside a word (issue 22), and keep every
detail when written to a file."""

from __future__ import annotations

import io
import logging

from bfc.common.log_lines import FILE_FORMAT, TerminalFormatter, setup_logging


def _record(message: str) -> logging.LogRecord:
    return logging.LogRecord("bfc.coordinator.service.loop", logging.INFO, __file__, 1,
                             message, None, None)


def test_terminal_lines_wrap_at_spaces_under_80_columns() -> None:
    message = ("run 17 (bidi_ens_td_lambda population=30) finished 2000 generations; "
               "checkpoint written to /tmp/a-rather-long-directory-name/population-study.db "
               "in 0.4 s, 3 runs still waiting for a worker")
    text = TerminalFormatter(width=80).format(_record(message))
    lines = text.splitlines()
    assert len(lines) > 1
    # whole words only: the words of the lines are the message's words, in order
    assert " ".join(text.split()[2:]) == message
    for line in lines[1:]:
        assert line.startswith(" " * 14) and not line[14].isspace()
    long_word = "/tmp/a-rather-long-directory-name/population-study.db"
    assert all(len(line) <= 79 for line in lines if long_word not in line)
    assert any(long_word in line.split() for line in lines)  # its own, unbroken


def test_a_file_gets_the_full_record_on_one_line() -> None:
    stream = io.StringIO()
    root = logging.getLogger()
    saved = root.handlers[:], root.level
    root.handlers = []
    try:
        setup_logging(logging.INFO, FILE_FORMAT, stream)
        logging.getLogger("bfc.test").info("a message " * 20)
    finally:
        root.handlers, _ = saved[0], root.setLevel(saved[1])
    [line] = stream.getvalue().splitlines()
    assert " INFO bfc.test: a message" in line and "," in line.split()[1]  # milliseconds
