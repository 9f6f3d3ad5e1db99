"""The writer claim: one live coordinator per results database.

``bfc-coordinator start`` and ``resume`` hold the claim while they write a database: the one
row of table ``owner`` (schema migration 4; the table keeps its name) names the process
(host, pid, experiment, command, start time) and carries a heartbeat, refreshed every
HEARTBEAT_SECONDS by a small thread of its own on its own connection, so the service loop
never waits for it. A second ``start`` or
``resume`` of the same database is refused, before it writes anything, while the claim is live.
It takes the claim over, and says so, when the holder is gone:

- on the same host, when the holder's pid is not running (or is another program now). A
  living coordinator keeps its claim there even with an old heartbeat: it may be paused on a
  locked database, which stops its heartbeat too;
- on another host, when the heartbeat is older than STALE_SECONDS (the hosts' clocks are
  trusted to agree within seconds).

Every write of the holder checks, inside its transaction, that the row is still its own
(:meth:`WriterClaim.check`), so no two coordinators ever commit to one database, even after a
takeover. ``join`` processes never open the database and hold no claim; ``bfc-results`` only
reads. A clean exit deletes the row.
"""

from __future__ import annotations

import logging
import os
import secrets
import socket
import sqlite3
import threading
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from bfc.common.errors import StorageError
from bfc.coordinator.store.schema import now_text
from bfc.coordinator.store.write_retry import retrying, transaction

log = logging.getLogger("bfc.coordinator")

HEARTBEAT_SECONDS = 5.0  #: how often the holder refreshes its heartbeat
STALE_SECONDS = 30.0  #: a heartbeat older than this frees the claim (holder on another host)
_COLUMNS = "token, host, pid, experiment_id, command, started_at, heartbeat_at"


class WriterClaimRefusedError(StorageError):
    """Another live coordinator serves the database (exit code 2; nothing was written)."""


class WriterClaimLostError(StorageError):
    """This coordinator's claim was taken over by another process: it must not write."""


@dataclass(frozen=True)
class Holder:
    token: str
    host: str
    pid: int
    experiment_id: str | None
    command: str | None
    started_at: str
    heartbeat_at: str

    def heartbeat_age(self, now: float) -> float:
        """Seconds since the last heartbeat (wall clock)."""
        try:
            beat = datetime.strptime(self.heartbeat_at, "%Y-%m-%dT%H:%M:%S.%fZ")
        except (TypeError, ValueError):
            return float("inf")
        return now - beat.replace(tzinfo=UTC).timestamp()

    def describe(self, now: float) -> str:
        return (f"host {self.host}, pid {self.pid}, experiment {self.experiment_id}, "
                f"heartbeat {self.heartbeat_age(now):.0f} s ago")


def _pid_running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # someone else's process: it exists
    except OSError:
        return False
    return True


def _is_coordinator(pid: int) -> bool:
    """Whether the running ``pid`` looks like a bfc process (True where /proc cannot say)."""
    try:
        command = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return True
    return b"bfc" in command


def stale_reason(holder: Holder, host: str, now: float) -> str | None:
    """Why ``holder``'s claim may be taken over, or None while it is live."""
    if holder.host == host:
        if holder.pid == os.getpid():
            return f"pid {holder.pid} is this process now"
        if not _pid_running(holder.pid):
            return f"pid {holder.pid} is not running"
        if not _is_coordinator(holder.pid):
            return f"pid {holder.pid} is another program now"
        return None
    age = holder.heartbeat_age(now)
    if age > STALE_SECONDS:
        return f"its heartbeat is {age:.0f} s old (more than {STALE_SECONDS:.0f} s)"
    return None


def current_holder(db: Any) -> Holder | None:
    row = db.execute(f"select {_COLUMNS} from owner where id = 1").fetchone()
    return None if row is None else Holder(*row)


class WriterClaim:
    """This process's claim on one database (see the module docstring)."""

    def __init__(self, path: Path, experiment_id: str, command: str, clock=time.time) -> None:
        self.path = Path(path)
        self.experiment_id = experiment_id
        self.command = command
        self.token = secrets.token_hex(8)
        self.host = socket.gethostname()
        self.pid = os.getpid()
        self.clock = clock
        self.lost = False  #: set by the heartbeat when the row is no longer this process's
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def acquire(self, db: Any, wait_seconds: float) -> str | None:
        """Take the claim (waiting up to ``wait_seconds`` for a locked database) and start the
        heartbeat; returns what to tell the user of a claim taken over, if one was. Raises
        WriterClaimRefusedError, having written nothing, while another coordinator holds it."""

        def take() -> str | None:
            holder = current_holder(db)
            note = None
            if holder is not None:
                now = self.clock()
                why = stale_reason(holder, self.host, now)
                if why is None:
                    raise WriterClaimRefusedError(
                        f"{self.path} is served by another coordinator ({holder.describe(now)}); "
                        "stop it first, or add processes to it with `bfc-coordinator join`")
                note = (f"taking over {self.path} from the coordinator that held it "
                        f"({holder.describe(now)}): {why}")
            stamp = now_text()
            db.execute(
                f"insert or replace into owner (id, {_COLUMNS}) values (1, ?, ?, ?, ?, ?, ?, ?)",
                [self.token, self.host, self.pid, self.experiment_id, self.command, stamp,
                 stamp])
            return note

        note = retrying(lambda: transaction(db, take, "cannot take the writer claim"),
                        wait_seconds)
        self._thread = threading.Thread(target=self._beat, name="bfc-writer-claim-heartbeat",
                                        daemon=True)
        self._thread.start()
        return note

    def check(self, db: Any) -> None:
        """Inside a write transaction: raise WriterClaimLostError unless the claim is ours."""
        holder = current_holder(db)
        if holder is None or holder.token != self.token:
            self.lost = True
            taken = "nobody" if holder is None else holder.describe(self.clock())
            raise WriterClaimLostError(
                f"{self.path} is no longer served by this coordinator (its writer claim now "
                f"names {taken}); stopping without writing")

    def set_experiment(self, db: Any, experiment_id: str, wait_seconds: float) -> None:
        """Name the experiment served (resume continues an old one)."""
        if experiment_id == self.experiment_id:
            return
        self.experiment_id = experiment_id
        retrying(lambda: transaction(db, lambda: db.execute(
            "update owner set experiment_id = ? where id = 1 and token = ?",
            [experiment_id, self.token]), "cannot update the writer claim"), wait_seconds)

    def release(self, db: Any, wait_seconds: float = 2.0) -> bool:
        """Stop the heartbeat and delete the claim (False if the database would not let us;
        the claim then frees itself: this pid is gone, and its heartbeat goes stale)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=HEARTBEAT_SECONDS + 2)
        try:
            retrying(lambda: transaction(db, lambda: db.execute(
                "delete from owner where id = 1 and token = ?", [self.token]),
                "cannot release the writer claim"), wait_seconds)
        except StorageError as error:
            log.warning("writer claim not released (%s); it frees itself once this process "
                        "has exited", error)
            return False
        return True

    def _beat(self) -> None:
        """The heartbeat thread: its own connection, one tiny transaction every few
        seconds; a locked or full database skips a beat."""
        try:
            connection = sqlite3.connect(str(self.path), timeout=1.0, isolation_level=None)
        except sqlite3.Error as error:
            log.warning("writer claim heartbeat cannot open %s: %s", self.path, error)
            return
        try:
            while not self._stop.wait(HEARTBEAT_SECONDS):
                try:
                    connection.execute("BEGIN IMMEDIATE")
                    changed = connection.execute(
                        "update owner set heartbeat_at = ? where id = 1 and token = ?",
                        [now_text(), self.token]).rowcount
                    connection.execute("COMMIT")
                except sqlite3.Error as error:
                    if connection.in_transaction:
                        try:
                            connection.execute("ROLLBACK")
                        except sqlite3.Error:
                            pass
                    log.debug("writer claim heartbeat skipped: %s", error)
                    continue
                if changed == 0:
                    self.lost = True
                    log.error("the writer claim of %s was taken over by another process",
                              self.path)
                    return
        finally:
            connection.close()
