"""Rows a coordinator could not write, kept in a file beside the database until it can.

When the results database stays locked (or full) for longer than a stopping coordinator waits
(``--db-wait-seconds``), the coordinator does not drop what it holds in memory: it writes the
store's buffer (store/write_buffer.py: generations rows, run statuses, events, checkpoints,
evaluations, final states, logging teams) to ``<database>.unsaved`` and exits with code 3. The
next ``bfc-coordinator start`` or ``resume`` of that database, once it holds the writer claim,
writes the file's contents first (redone generations are checked as always,
store/redone_rows.py) and deletes it; then it continues the unfinished runs.

The file is a msgpack map (format, experiment, time, reason, the buffer), written to a
temporary name, synced and renamed, so it is either whole or absent. A second stop while a
file is there adds to it (its older rows go first).
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

import msgpack

from bfc.common.errors import StorageError
from bfc.coordinator.store.schema import now_text

log = logging.getLogger("bfc.coordinator")

UNSAVED_FORMAT = 1


def unsaved_path(db_path: Path) -> Path:
    """Where the rows of ``db_path`` that could not be written are kept."""
    return Path(f"{db_path}.unsaved")


def _read(path: Path) -> dict[str, Any]:
    try:
        body = msgpack.unpackb(path.read_bytes(), raw=False, strict_map_key=False)
    except (OSError, ValueError, msgpack.UnpackException) as error:
        raise StorageError(f"{path} cannot be read ({error}); move it away to continue "
                           "without the rows it holds") from None
    if not isinstance(body, dict) or body.get("format") != UNSAVED_FORMAT:
        raise StorageError(f"{path} is not a file of unsaved bfc rows; move it away")
    return body


def save(store: Any, db_path: Path, reason: str) -> Path:
    """Write everything ``store`` holds to the unsaved-rows file of ``db_path`` (adding to one
    already there); raises OSError if the file cannot be written (a full disk)."""
    path = unsaved_path(db_path)
    if path.exists():
        store.buffer.hold(_read(path)["held"])
    body = {"format": UNSAVED_FORMAT, "experiment_id": store.experiment_id,
            "saved_at": now_text(), "reason": reason, "held": store.buffer.held()}
    temporary = path.with_name(path.name + ".tmp")
    try:
        with open(temporary, "wb") as handle:
            handle.write(msgpack.packb(body, use_bin_type=True))
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, path)
    except BaseException:  # a full disk: leave no partial (often 0-byte) file behind
        temporary.unlink(missing_ok=True)
        raise
    return path


def take(store: Any, db_path: Path) -> tuple[Path, int] | None:
    """Load the unsaved-rows file of ``db_path`` into ``store``'s buffer, if there is one:
    (its path, the generations rows in it). The caller flushes, then :func:`discard`s it."""
    path = unsaved_path(db_path)
    if not path.exists():
        return None
    body = _read(path)
    rows = store.buffer.hold(body["held"])
    log.info("%s: %d generation row(s) kept by experiment %s (%s, %s)", path, rows,
             body.get("experiment_id"), body.get("reason"), body.get("saved_at"))
    return path, rows


def discard(db_path: Path) -> None:
    """Delete the unsaved-rows file once its contents are in the database."""
    unsaved_path(db_path).unlink(missing_ok=True)


def keep(store: Any, db_path: Path, error: Any, waited: float, resume: str | None = None) -> str:
    """Keep everything ``store`` holds beside ``db_path`` after waiting ``waited`` seconds in
    vain for it (``error``: the last DatabaseUnwritableError); returns what to tell the user
    (``resume``: the command that continues, default ``bfc-coordinator resume --db DB``)."""
    resume = resume or f"bfc-coordinator resume --db {db_path}"
    held = store.unsaved_rows()
    path = unsaved_path(db_path)
    cause = f"{db_path} stayed {error.reason} (waited {waited:.0f} s)"
    if store.buffer.empty():
        return f"stopped: {cause}; nothing was lost; try again once it can be written"
    store.add_event("stopped_unwritable", f"{error}; {held} row(s) kept in {path}")
    try:
        save(store, db_path, error.reason)
    except OSError as problem:
        log.error("cannot write %s: %s", path, problem)
        return (f"error: {cause}, and the {held} row(s) held could not be kept beside it "
                f"either ({problem}); `{resume}` computes them "
                "again from the last stored checkpoints")
    return (f"stopped: {cause}; the {held} row(s) not written are kept in {path}. Once the "
            f"database can be written, `{resume}` writes them "
            "and continues every unfinished run")


def write_back(store: Any, db_path: Path) -> str | None:
    """Write the unsaved-rows file of ``db_path`` into the database (waiting for it as the
    store does) and delete it; returns what to tell the user, or None if there was none."""
    found = take(store, db_path)
    if found is None:
        return None
    path, rows = found
    store.flush_waiting()
    discard(db_path)
    return (f"wrote the {rows} generation row(s) kept in {path} by a coordinator that could "
            "not write them")
