"""Local worker processes started by ``bfc-coordinator start`` (docs/design.md §1.3: new
processes, never forks).

Each worker is a separate ``python -m bfc.workers.cli`` process with its own Zenoh session. A
local worker that dies unexpectedly is started again (a bounded number of times), so a crash costs
one batch's re-queue, not the run's throughput.
"""

from __future__ import annotations

import logging
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

log = logging.getLogger("bfc.coordinator")

MAX_RESTARTS = 10


def connect_endpoint(listen: str) -> str:
    """Where a local worker connects to reach a coordinator listening on ``listen``."""
    protocol, _, address = listen.partition("/")
    host, _, port = address.rpartition(":")
    if host in {"0.0.0.0", "[::]", "::"}:
        host = "127.0.0.1"
    return f"{protocol}/{host}:{port}"


@dataclass
class LocalWorkers:
    """A pool of ``count`` local worker processes serving ``experiment`` at ``connect``, each
    with the coordinator's Zenoh config file, if any (its TLS certificates or credentials)."""

    count: int
    connect: str
    experiment: str
    zenoh_config: Path | None = None
    processes: list[subprocess.Popen] = field(default_factory=list)
    restarts: int = 0
    gave_up: bool = False

    def command(self) -> list[str]:
        return [
            sys.executable,
            "-m",
            "bfc.workers.cli",
            "--connect",
            self.connect,
            "--experiment",
            self.experiment,
            "--procs",
            "1",
            "--quiet",
            *self.zenoh_config_option(),
        ]

    def zenoh_config_option(self) -> list[str]:
        return [] if self.zenoh_config is None else ["--zenoh-config", str(self.zenoh_config)]

    def start(self) -> None:
        for _ in range(self.count):
            self.processes.append(self._spawn())

    def _spawn(self) -> subprocess.Popen:
        return subprocess.Popen(self.command(), stdin=subprocess.DEVNULL)

    def watch(self) -> None:
        """Restart workers that exited on their own (called from the service loop's tick)."""
        for index, process in enumerate(self.processes):
            code = process.poll()
            if code is None:
                continue
            if self.restarts >= MAX_RESTARTS:
                if not self.gave_up:
                    self.gave_up = True
                    log.error(
                        "local workers keep failing (last exit code %s); not starting more. "
                        "Runs continue only if remote workers join (bfc-worker --connect %s)",
                        code,
                        self.connect,
                    )
                continue
            self.restarts += 1
            log.warning("local worker %d exited with %s; starting another", process.pid, code)
            self.processes[index] = self._spawn()

    def stop(self, timeout: float = 5.0) -> None:
        for process in self.processes:
            if process.poll() is None:
                process.terminate()
        until = time.monotonic() + timeout
        for process in self.processes:
            try:
                process.wait(max(0.0, until - time.monotonic()))
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


class MemberProcesses(LocalWorkers):
    """``count`` joined coordinator processes on this machine (``start --procs``), each
    leasing runs from this one over Zenoh, restarted like local workers if they die."""

    def __init__(self, count: int, connect: str, experiment: str, settings) -> None:
        super().__init__(count, connect, experiment, settings.zenoh_config)
        self.settings = settings

    def command(self) -> list[str]:
        settings = self.settings
        return [
            sys.executable, "-m", "bfc.coordinator.app", "join",
            "--connect", self.connect, "--experiment", self.experiment,
            "--workers", str(settings.workers),
            "--apply-threads", str(settings.apply_threads),
            "--max-active-runs", str(settings.max_active_runs),
            "--checkpoint-seconds", str(settings.checkpoint_seconds),
            "--quiet", *self.zenoh_config_option(),
        ]
