"""What a user sees in a real 80-column terminal (issue 22): a tmux pane of 80 columns runs a
small grid study (its start line, progress and end summary), then ``bfc-results table`` and
``runs`` on it. No line may be wider than the pane: tmux's capture of the pane with wrapped
lines joined (``capture-pane -J``) must equal the plain capture, so the terminal never broke
a line, let alone inside a word; and the arms' labels appear whole.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.support.processes import free_port

pytestmark = [pytest.mark.integration, pytest.mark.slow]

WIDTH = 80
STUDY = """variant = ["bidi_ens_td_lambda", "sarsa_td_lambda"]
runs = 1
generations = 30
evaluation_episodes = 2

[grid]
"cem.population,cem.reinserted" = [[30, 22], [50, 37]]
"""
LABELS = ("bidi_ens_td_lambda population=30 reinserted=22",
          "sarsa_td_lambda population=50 reinserted=37")


def _tmux(*arguments: str) -> str:
    return subprocess.run(["tmux", *arguments], check=True, capture_output=True,
                          text=True).stdout


def _run_in_pane(session: str, script: Path, done_file: Path, timeout: float) -> None:
    """Run ``script`` in the pane (a short command line, so the shell's echo never wraps)."""
    _tmux("send-keys", "-t", session, f"sh {script.name}", "Enter")
    deadline = time.monotonic() + timeout
    while not done_file.exists():
        assert time.monotonic() < deadline, _tmux("capture-pane", "-p", "-t", session)
        time.sleep(0.5)
    time.sleep(0.5)  # the last lines reach the pane


@pytest.fixture
def pane(tmp_path: Path):
    if shutil.which("tmux") is None:
        pytest.skip("tmux is not installed")
    session = f"bfc-80-{tmp_path.name}"
    _tmux("new-session", "-d", "-s", session, "-x", str(WIDTH), "-y", "200",
          "-c", str(tmp_path), "env PS1='$ ' bash --norc --noprofile")  # a short prompt
    _tmux("set-option", "-t", session, "history-limit", "5000")
    try:
        yield session
    finally:
        subprocess.run(["tmux", "kill-session", "-t", session], capture_output=True)


def test_a_grid_study_in_an_80_column_terminal(tmp_path: Path, pane: str) -> None:
    (tmp_path / "study.toml").write_text(STUDY)
    bin_dir = Path(sys.executable).parent
    (tmp_path / "study.sh").write_text(
        f"{bin_dir}/bfc-coordinator start --config study.toml --db study.db "
        f"--listen tcp/127.0.0.1:{free_port()} --workers 1\n"
        f"{bin_dir}/bfc-results table --db study.db\n"
        f"{bin_dir}/bfc-results runs --db study.db\n"
        "touch study.done\n")
    _run_in_pane(pane, tmp_path / "study.sh", tmp_path / "study.done", timeout=600)
    plain = _tmux("capture-pane", "-p", "-S", "-", "-t", pane)
    joined = _tmux("capture-pane", "-p", "-J", "-S", "-", "-t", pane)
    lines = [line.rstrip() for line in plain.splitlines() if line.strip()]
    assert lines == [line.rstrip() for line in joined.splitlines() if line.strip()], plain
    assert all(len(line) <= WIDTH for line in lines)  # no line was wrapped by the terminal
    words = " ".join(" ".join(lines).split())
    assert "per arm:" in words and "next: bfc-results table --db study.db" in words, plain
    for label in LABELS:  # whole; if wrapped by the program, then at a space
        assert label in words, plain
    assert "converged scores in study.db" in words and "runs in study.db" in words
