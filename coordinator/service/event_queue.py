"""What bad and excess messages may cost: rejections counted per interval, a bounded intake.

A peer that sends garbage must not be able to fill the database, the log or the memory. Two
pieces bound that cost:

- :class:`Rejections` counts refused messages per *kind* (the reason class: ``not msgpack``,
  ``wrong experiment``, ``bad field``, ``busy``...) and *sender* (the worker or member id when
  it can be read, else ``unknown``) over an interval (60 s). When the interval closes (and at
  exit) the loop writes one ``rejected_messages`` event per (kind, sender) with the count, the
  keys it came on and the first few examples, truncated. The log says the first rejection of
  a kind at once (unless the kind was seen in the interval before) and sums up the rest once
  per interval. At most ``MAX_SENDERS`` (kind, sender) pairs are kept per interval; further
  senders count under ``others``, so made-up ids cannot multiply the rows.
- :class:`EventQueue` is the service loop's queue. Internal events (applies, local rollouts)
  and liveliness changes always go in; a query from outside goes in only while fewer than
  ``MAX_WAITING_QUERIES`` wait and their payloads hold less than ``MAX_WAITING_BYTES`` (one
  query is always let in when none waits, whatever its size). A query over the bound is
  answered ``busy`` at once from the Zenoh callback's thread (through its reply handle), and
  counted as a rejection; so is one whose payload is over its key's cap (``oversize``: Zenoh's
  low-pass filter drops those sent to the key itself, common/zenoh_sessions.py, but not those
  sent to a wildcard such as ``bfc/**``, which reach every queryable). Neither is read.
- Memory: glibc keeps what Zenoh's threads free in their own arenas, so each big message
  (even one to a key nobody serves) used to leave its buffers' worth resident (measured: six
  50 MB queries to an unserved key, +100 MB kept). When the loop comes back for events after
  a query of ``BIG_PAYLOAD_BYTES`` or more, and once every ``TRIM_SECONDS`` anyway, the queue
  gives the freed memory back (``malloc_trim``, 16 ms for those 100 MB).

Both are thread-safe: Zenoh callbacks count ``busy`` queries while the loop's thread counts the
rest and writes the rows.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import msgpack

from bfc.common.memory_return import give_back_memory
from bfc.common.zenoh_sessions import MAX_MESSAGE_BYTES, MAX_REQUEST_BYTES, MAX_RESULT_BYTES
from bfc.coordinator.service.events import RESULT, RUN_LEASE, RUN_ROWS, STATUS, WORK, Asked

log = logging.getLogger("bfc.coordinator")

INTERVAL_SECONDS = 60.0  #: rejections are summed up over this long
EXAMPLES_KEPT = 3  #: examples kept per (kind, sender) and interval
EXAMPLE_CHARS = 200  #: each example is cut to this many characters
MAX_SENDERS = 16  #: (kind, sender) pairs kept per interval; more count under OTHERS
REREAD_BYTES = 2**20  #: a refused payload up to this size is decoded again for its sender
OTHERS = "others"
UNKNOWN = "unknown"
EVENT_KIND = "rejected_messages"

#: Queries from outside waiting for the loop. Each worker and each joined process has at most
#: one query in flight, so this leaves room for a thousand of them (Zenoh's own default cap of
#: sessions is 1000) and still bounds what a flood can pile up.
MAX_WAITING_QUERIES = 1024
#: Their payloads' bytes (the first waiting query is let in whatever its size). Four run
#: reports with a 16 MB checkpoint each; a joined process told ``busy`` sends its report
#: again at its next flush (it keeps what it could not send).
MAX_WAITING_BYTES = 64 * 2**20

BIG_PAYLOAD_BYTES = 8 * 2**20  #: after a query this big, freed memory is given back
TRIM_SECONDS = 60.0  #: and at least this often

#: The largest payload a query may carry, by the role of its key (``where``).
QUERY_LIMITS = {WORK: MAX_REQUEST_BYTES, STATUS: MAX_REQUEST_BYTES,
                RUN_LEASE: MAX_REQUEST_BYTES, RESULT: MAX_RESULT_BYTES,
                RUN_ROWS: MAX_MESSAGE_BYTES}

#: (start of a ProtocolError's text, the kind it is counted as); anything else is a bad field
_KINDS = (
    ("query has no payload", "no payload"),
    ("not a msgpack message", "not msgpack"),
    ("message is not a map", "not a map"),
    ("protocol version", "wrong version"),
    ("message for experiment", "wrong experiment"),
    ("message has no type", "wrong type"),
    ("unexpected ", "wrong type"),
)


def kind_of(error: Exception | str) -> str:
    """The reason class of a refused message, from the validation error's text."""
    text = str(error)
    for start, kind in _KINDS:
        if text.startswith(start):
            return kind
    return "bad field"


def sender_of(body: Any, payload: Any = None) -> str:
    """The worker or member id a decoded message names, or ``unknown``. Without ``body`` (its
    envelope was refused: wrong version, wrong experiment), a small ``payload`` (bytes or
    Zenoh bytes) is decoded again to find the id."""
    if body is None and payload is not None and len(payload) <= REREAD_BYTES:
        try:
            raw = payload if isinstance(payload, bytes) else payload.to_bytes()
            body = msgpack.unpackb(raw, raw=False, strict_map_key=False)
        except Exception:  # not msgpack at all: msgpack raises several unrelated types
            body = None
    if isinstance(body, dict):
        for name in ("worker_id", "member_id"):
            value = body.get(name)
            if isinstance(value, str) and 0 < len(value) <= 128:
                return printable(value, 64)
    return UNKNOWN


def printable(text: str, limit: int = EXAMPLE_CHARS) -> str:
    """``text`` cut to ``limit`` characters, anything unprintable replaced (no log injection)."""
    cut = "".join(c if c.isprintable() else "?" for c in text[:limit])
    return cut + ("..." if len(text) > limit else "")


@dataclass
class _Tally:
    count: int = 0
    keys: dict[str, int] = field(default_factory=dict)
    examples: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class RejectionRow:
    """One ``rejected_messages`` event: its detail (JSON) and sender (None when unknown)."""

    detail: str
    worker_id: str | None


class Rejections:
    """Refused messages, counted per (kind, sender) and interval; thread-safe."""

    def __init__(self, clock: Callable[[], float] = time.monotonic,
                 interval: float = INTERVAL_SECONDS, logger: logging.Logger = log) -> None:
        self._clock = clock
        self._interval = interval
        self._log = logger
        self._lock = threading.Lock()
        self._opened: float | None = None  # when the open interval's first rejection came
        self._tallies: dict[tuple[str, str], _Tally] = {}
        self._previous_kinds: set[str] = set()  # kinds of the last closed interval
        self._closed_at = float("-inf")  # when it closed
        self._closed: list[RejectionRow] = []
        self._said = 0  # rejections of the open interval already logged one by one
        self.total = 0  #: every rejection counted since the start

    def record(self, kind: str, sender: str, where: str, example: str) -> None:
        """Count one refused message (``where``: the key's role, e.g. ``result``)."""
        with self._lock:
            now = self._clock()
            self._roll(now)
            if self._opened is None:
                self._opened = now
            recent = self._previous_kinds if now - self._closed_at < self._interval else ()
            new_kind = kind not in recent and not any(seen == kind for seen, _ in self._tallies)
            pair = (kind, sender)
            if pair not in self._tallies and len(self._tallies) >= MAX_SENDERS:
                pair = (kind, OTHERS)
            tally = self._tallies.setdefault(pair, _Tally())
            tally.count += 1
            tally.keys[where] = tally.keys.get(where, 0) + 1
            if len(tally.examples) < EXAMPLES_KEPT:
                tally.examples.append(printable(f"{where}: {example}"))
            self.total += 1
            if new_kind:
                self._said += 1
        if new_kind:
            self._log.warning(
                "rejected a %s message from %s (%s): %s; further rejections are summed up "
                "every %.0f s (events of kind %r)", where, sender, kind,
                printable(str(example)), self._interval, EVENT_KIND)

    def take_rows(self, final: bool = False) -> list[RejectionRow]:
        """The rows of the intervals closed by now (and of the open one when ``final``)."""
        with self._lock:
            self._roll(self._clock(), force=final)
            rows, self._closed = self._closed, []
        return rows

    def write(self, store, final: bool = False) -> int:
        """Add the closed intervals' rows to ``store`` (the loop's thread only); how many."""
        rows = self.take_rows(final)
        for row in rows:
            store.add_event(EVENT_KIND, row.detail, worker_id=row.worker_id)
        return len(rows)

    def _roll(self, now: float, force: bool = False) -> None:
        """Close the open interval if it is over (or ``force``); under the lock."""
        if self._opened is None or not (force or now >= self._opened + self._interval):
            return
        seconds = round(now - self._opened, 3)
        by_kind: dict[str, list[int]] = {}
        for (kind, sender), tally in self._tallies.items():
            self._closed.append(RejectionRow(json.dumps({
                "kind": kind, "sender": sender, "count": tally.count, "keys": tally.keys,
                "seconds": seconds, "examples": tally.examples,
            }), None if sender in (UNKNOWN, OTHERS) else sender))
            counts = by_kind.setdefault(kind, [0, 0])
            counts[0] += tally.count
            counts[1] += 1
        total = sum(count for count, _ in by_kind.values())
        if total > self._said:
            self._log.warning(
                "rejected %d message(s) in the last %.0f s: %s", total, seconds, ", ".join(
                    f"{count} {kind} (from {senders} sender{'s' * (senders > 1)})"
                    for kind, (count, senders) in sorted(by_kind.items())))
        self._previous_kinds, self._closed_at = set(by_kind), now
        self._tallies = {}
        self._opened = None
        self._said = 0


class EventQueue(queue.Queue):
    """The service loop's queue, with a bound on what peers outside can put in it.

    A query from outside (an :class:`~bfc.coordinator.service.events.Asked`) is offered with
    :meth:`put_query`; every other event
    (applies, local rollouts, liveliness changes) with ``put``, which never refuses."""

    def __init__(self, experiment: str, rejections: Rejections,
                 max_queries: int = MAX_WAITING_QUERIES,
                 max_bytes: int = MAX_WAITING_BYTES,
                 clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__()
        self.experiment = experiment
        self.rejections = rejections
        self.max_queries = max_queries
        self.max_bytes = max_bytes
        self.waiting = 0  #: queries in the queue now
        self.waiting_bytes = 0  #: their payloads' bytes
        self._clock = clock
        self._trim_due = False
        self._next_trim = clock() + TRIM_SECONDS
        self.trims = 0  #: times freed memory was given back

    def get(self, block: bool = True, timeout: float | None = None) -> Any:
        """``queue.Queue.get``; a blocking call first gives freed memory back if a big query
        came since the last time, or ``TRIM_SECONDS`` passed (the loop has handled every event
        it took before it blocks again, so their buffers are free by then)."""
        if block and (self._trim_due or self._clock() >= self._next_trim):
            self._trim_due = False
            self._next_trim = self._clock() + TRIM_SECONDS
            give_back_memory()
            self.trims += 1
        return super().get(block, timeout)

    def put_query(self, event: Asked, where: str | None = None) -> bool:
        """Queue ``event`` unless the bound is reached or its payload is over its key's cap;
        else answer the query now with an error (``busy``, ``oversize``), count it, and return
        False. ``where``: the key's role (default: the query's own kind)."""
        asked = _asked(event)
        size = _size(asked)
        where = where or asked.kind
        limit = QUERY_LIMITS.get(where, MAX_MESSAGE_BYTES)
        with self.mutex:
            full = self.waiting >= self.max_queries or (
                self.waiting > 0 and self.waiting_bytes + size > self.max_bytes)
            waiting = self.waiting
        if size > limit:
            reason, example = "oversize", f"a payload of {size} bytes, over {limit}"
        elif full:
            reason, example = "busy", f"{waiting} queries were waiting"
        else:
            self.put(event)
            return True
        self.rejections.record(reason, UNKNOWN, where, example)
        self._trim_due = self._trim_due or size >= BIG_PAYLOAD_BYTES
        asked.handle.refuse(reason)
        return False

    # queue.Queue's hooks, called under its mutex
    def _put(self, item: Any) -> None:
        super()._put(item)
        asked = _asked(item)
        if asked is not None:
            self.waiting += 1
            self.waiting_bytes += _size(asked)

    def _get(self) -> Any:
        item = super()._get()
        asked = _asked(item)
        if asked is not None:
            size = _size(asked)
            self.waiting -= 1
            self.waiting_bytes -= size
            # handled before the loop blocks again: give its buffers back then
            self._trim_due = self._trim_due or size >= BIG_PAYLOAD_BYTES
        return item


def _asked(event: Any) -> Asked | None:
    """The event if it is a query."""
    return event if isinstance(event, Asked) else None


def _size(asked: Asked) -> int:
    return asked.nbytes
