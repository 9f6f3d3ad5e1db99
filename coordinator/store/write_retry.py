"""Write transactions that wait for a busy database, and the pause while it refuses writes.

Every write of bfc is one ``BEGIN IMMEDIATE`` transaction (:func:`transaction`). IMMEDIATE
takes the write lock before anything is read, so SQLite waits the connection's busy timeout
for another writer. A deferred transaction that reads first cannot wait: when it has to
upgrade its read lock to a write lock while another connection writes, SQLite answers
SQLITE_BUSY at once (waiting could deadlock), which is how a coordinator once gave up its last
flush within milliseconds of another process taking the lock.

A write that still fails raises DatabaseLockedError (another process holds the lock) or
DatabaseFullError ("database or disk is full"), both DatabaseUnwritableError; the transaction
is rolled back and the caller keeps what it was to write. Then:

- :func:`retrying` tries again after growing pauses (:class:`Backoff`) for a bounded time: for
  the writes of start-up and the last flush of a coordinator;
- :class:`WritePause` is the results store's record of a refusal while runs go on: since when
  and why, when the next try is due (so the service loop does not wait a busy timeout at every
  flush), and the log lines that say so.
"""

from __future__ import annotations

import logging
import sqlite3
import time
from collections.abc import Callable
from typing import Any, TypeVar

from bfc.common.errors import StorageError

log = logging.getLogger("bfc.coordinator")
T = TypeVar("T")

_SQLITE_BUSY, _SQLITE_LOCKED, _SQLITE_FULL = 5, 6, 13
#: first and longest pause between two tries of a refused write (each try also waits the
#: connection's busy timeout for a lock)
FIRST_PAUSE_SECONDS = 0.25
LONGEST_PAUSE_SECONDS = 8.0
#: how often a pause that goes on is said again in the log
REMIND_SECONDS = 30.0
#: rows (generations, events, logging teams) held in memory while the database refuses
#: writes, before the coordinator stops (--max-unsaved-rows): about 130 MB of Python objects,
#: and at this 2-core machine's sweep rate (~150 generations/s) half an hour of a locked
#: database
MAX_UNSAVED_ROWS = 250_000
#: how long start-up, a stopping and a finishing coordinator wait for a database that refuses
#: writes (--db-wait-seconds) before they give up (exit code 3)
WAIT_SECONDS = 300.0


class DatabaseUnwritableError(StorageError):
    """The database refuses writes for now (locked by another process, or full); what was to
    be written is kept and the write can be tried again."""

    reason = "not writable"


class DatabaseLockedError(DatabaseUnwritableError):
    """Another process holds a write lock on the database for longer than the busy timeout."""

    reason = "locked by another process"


class DatabaseFullError(DatabaseUnwritableError):
    """SQLite says "database or disk is full" (the disk, a quota, or max_page_count)."""

    reason = "full (no space left)"


def unwritable_or_none(error: sqlite3.Error, where: str) -> DatabaseUnwritableError | None:
    """The DatabaseUnwritableError that ``error`` means, or None for any other error."""
    code = getattr(error, "sqlite_errorcode", None)
    primary = None if code is None else code & 0xFF  # SQLITE_BUSY_SNAPSHOT is BUSY too
    text = str(error)
    if primary in (_SQLITE_BUSY, _SQLITE_LOCKED) or "locked" in text or "busy" in text:
        return DatabaseLockedError(f"{where}: the database is locked by another process ({text})")
    if primary == _SQLITE_FULL or "is full" in text:
        return DatabaseFullError(f"{where}: the database or disk is full ({text})")
    return None


def _classified(error: sqlite3.Error, where: str) -> StorageError:
    unwritable = unwritable_or_none(error, where)
    return unwritable if unwritable is not None else StorageError(f"{where}: {error}")


def transaction(db: Any, operation: Callable[[], T], where: str = "cannot write results") -> T:
    """``operation()`` inside one BEGIN IMMEDIATE transaction of ``db`` (a sqlite_utils
    Database in autocommit mode), committed, or rolled back on any error; sqlite errors are
    raised as StorageError (DatabaseUnwritableError when locked or full)."""
    connection = db.conn
    try:
        connection.execute("BEGIN IMMEDIATE")
    except sqlite3.Error as error:
        raise _classified(error, where) from None
    try:
        result = operation()
        connection.execute("COMMIT")
        return result
    except BaseException as error:
        if connection.in_transaction:  # SQLITE_FULL may already have rolled it back
            try:
                connection.execute("ROLLBACK")
            except sqlite3.Error:
                log.debug("rollback failed after %s", error)
        if isinstance(error, sqlite3.Error):
            raise _classified(error, where) from None
        raise


class Backoff:
    """Pauses that double from FIRST_PAUSE_SECONDS up to LONGEST_PAUSE_SECONDS."""

    def __init__(self, first: float = FIRST_PAUSE_SECONDS,
                 longest: float = LONGEST_PAUSE_SECONDS) -> None:
        self.first = first
        self.longest = longest
        self._next = first

    def next(self) -> float:
        pause = self._next
        self._next = min(self.longest, pause * 2)
        return pause

    def reset(self) -> None:
        self._next = self.first


def retrying(
    attempt: Callable[[], T], wait_seconds: float,
    on_refused: Callable[[DatabaseUnwritableError], None] | None = None,
    sleep: Callable[[float], None] = time.sleep, clock: Callable[[], float] = time.monotonic,
) -> T:
    """``attempt()`` until it does not raise DatabaseUnwritableError, pausing with backoff
    between tries; after ``wait_seconds`` the last error is raised."""
    backoff = Backoff()
    until = clock() + wait_seconds
    while True:
        try:
            return attempt()
        except DatabaseUnwritableError as error:
            remaining = until - clock()
            if remaining <= 0:
                raise
            if on_refused is not None:
                on_refused(error)
            sleep(min(backoff.next(), remaining))


class WritePause:
    """The results store's flushes refused by the database: since when, why, what is held,
    and when to try again (the loop flushes every half second; a try waits the busy
    timeout, so tries are spaced out with backoff while the refusal lasts)."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self.clock = clock
        self.error: DatabaseUnwritableError | None = None
        self.since = 0.0
        self._next_try = 0.0
        self._reminded = 0.0
        self._backoff = Backoff()

    @property
    def active(self) -> bool:
        return self.error is not None

    def due(self) -> bool:
        """Whether a flush should try the database now."""
        return self.error is None or self.clock() >= self._next_try

    def refused(self, error: DatabaseUnwritableError, held: int, bound: int,
                reschedule: bool = True) -> None:
        """A flush failed; ``held``: rows kept in memory, ``bound``: where the coordinator
        stops; ``reschedule``: the next patient try is due after the next pause (False for a
        try that did not wait, which leaves the schedule as it was)."""
        now = self.clock()
        if self.error is None:
            self.since = self._reminded = now
            log.warning("paused: the results database is %s; %d row(s) kept in memory and "
                        "written as soon as it can be (the coordinator stops cleanly at %d)",
                        error.reason, held, bound)
        elif now - self._reminded >= REMIND_SECONDS:
            self._reminded = now
            log.warning("still paused for %.0f s: the results database is %s; %d row(s) kept "
                        "in memory (stops at %d)", now - self.since, error.reason, held, bound)
        self.error = error
        if reschedule:
            self._next_try = now + self._backoff.next()

    def seconds(self) -> float:
        return self.clock() - self.since if self.error is not None else 0.0

    def event_detail(self, held: int) -> str:
        """What the event row of a pause that is ending says."""
        reason = self.error.reason if self.error is not None else "not writable"
        return (f"writes paused for {self.seconds():.1f} s: the database was {reason}; "
                f"{held} row(s) kept in memory meanwhile, written now")

    def ended(self, held: int) -> None:
        """A flush succeeded: the pause (if any) is over."""
        if self.error is None:
            return
        log.warning("the results database is writable again after %.1f s; %d row(s) kept in "
                    "memory are written", self.seconds(), held)
        self.error = None
        self._backoff.reset()

    def text(self, held: int) -> str | None:
        """The progress display's line while paused, else None."""
        if self.error is None:
            return None
        what = "locked" if isinstance(self.error, DatabaseLockedError) else self.error.reason
        return (f"paused: database {what} for {self.seconds():.0f} s, {held} row(s) kept in "
                "memory")
