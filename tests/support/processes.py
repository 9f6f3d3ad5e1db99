"""Helpers that start real coordinator and worker processes for integration tests."""

from __future__ import annotations

import os
import socket
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

DETERMINISTIC_COLUMNS = (
    "run_id, generation, score, trace_lambda, mean_fitness, best_fitness, mean_return, "
    "best_return, critic_f, critic_error"
)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def environment() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def coordinator_command(db: Path, port: int, *arguments: str) -> list[str]:
    return [
        sys.executable, "-m", "bfc.coordinator.app", "start", "--db", str(db),
        "--listen", f"tcp/127.0.0.1:{port}", "--quiet", *arguments,
    ]


def start_coordinator(db: Path, port: int, *arguments: str, log: Path | None = None
                      ) -> subprocess.Popen:
    output = open(log, "wb") if log else subprocess.DEVNULL
    return subprocess.Popen(coordinator_command(db, port, *arguments), stdout=output,
                            stderr=subprocess.STDOUT, env=environment(),
                            stdin=subprocess.DEVNULL)


def start_worker(port: int, *arguments: str, log: Path | None = None) -> subprocess.Popen:
    output = open(log, "wb") if log else subprocess.DEVNULL
    command = [sys.executable, "-m", "bfc.workers.cli", "--connect", f"tcp/127.0.0.1:{port}",
               "--quiet", *arguments]
    return subprocess.Popen(command, stdout=output, stderr=subprocess.STDOUT,
                            env=environment(), stdin=subprocess.DEVNULL)


def run_coordinator(db: Path, *arguments: str, timeout: float = 300) -> subprocess.CompletedProcess:
    port = free_port()
    return subprocess.run(coordinator_command(db, port, *arguments), capture_output=True,
                          text=True, timeout=timeout, env=environment(),
                          stdin=subprocess.DEVNULL)


def generation_rows(db: Path) -> list[tuple]:
    """Every deterministic column of every generations row, keyed by (variant, seed)."""
    connection = sqlite3.connect(db)
    try:
        return connection.execute(
            "select runs.variant, runs.seed, g.generation, g.score, g.trace_lambda, "
            "g.mean_fitness, g.best_fitness, g.mean_return, g.best_return, g.critic_f, "
            "g.critic_error from generations g join runs on runs.id = g.run_id "
            "order by runs.variant, runs.seed, g.generation"
        ).fetchall()
    finally:
        connection.close()


def count(db: Path, sql: str, parameters: tuple = ()) -> int:
    if not db.exists():
        return 0
    connection = sqlite3.connect(db, timeout=5)
    try:
        return int(connection.execute(sql, parameters).fetchone()[0])
    except sqlite3.OperationalError:
        return 0
    finally:
        connection.close()


def wait_for(predicate, timeout: float, interval: float = 0.05) -> bool:
    until = time.monotonic() + timeout
    while time.monotonic() < until:
        if predicate():
            return True
        time.sleep(interval)
    return False


def start_in_process(db: Path, *arguments: str) -> tuple[int, str]:
    """``bfc-coordinator start --db DB ARGUMENTS`` run in this process: see
    :func:`coordinator_in_process`."""
    return coordinator_in_process("start", db, *arguments)


def coordinator_in_process(command: str, db: Path, *arguments: str, timeout: float = 300
                           ) -> tuple[int, str]:
    """``bfc-coordinator COMMAND --db DB ARGUMENTS`` (``start`` or ``resume``) run in this
    process by typer's CliRunner: the command's own code path (option parsing, planning, the
    writer claim, the store, the service loop and its local rollout threads over a real Zenoh
    session) without a process start, for a run whose process is not what a test is about (a
    reference, a command refused before it serves). The kernels are loaded already (the
    session's warm-up), so it costs the computing only. ``--listen`` (a free port),
    ``--procs 1`` and ``--quiet`` come first, so nothing is spawned unless the arguments ask.
    Past ``timeout`` seconds it is stopped as by Ctrl-C and the test fails. Returns (exit
    code, what it wrote to stderr)."""
    import _thread
    import logging
    import threading

    from typer.testing import CliRunner

    from bfc.coordinator.app.commands import app

    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    overdue = threading.Event()

    def interrupt() -> None:
        overdue.set()
        _thread.interrupt_main()  # the command's SIGINT handler: a clean stop

    watchdog = threading.Timer(timeout, interrupt)
    watchdog.start()
    try:
        result = CliRunner().invoke(app, [
            command, "--db", str(db), "--listen", f"tcp/127.0.0.1:{free_port()}",
            "--procs", "1", "--quiet", *arguments])
    finally:
        watchdog.cancel()
        for handler in root.handlers:  # the command's logging.basicConfig ends with it
            if handler not in handlers:
                root.removeHandler(handler)
        root.setLevel(level)
    if overdue.is_set():
        raise AssertionError(f"{command} did not finish in {timeout:.0f} s:\n"
                             f"{result.stderr[-3000:]}")
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        raise result.exception
    return result.exit_code, result.stderr
