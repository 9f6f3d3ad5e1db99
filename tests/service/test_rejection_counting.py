"""Rejected messages are counted per interval and sender, and the loop's queue bounds what
outside peers can pile up (coordinator/service/event_queue.py), with a fake clock and plain
queries (events.Asked with a fake reply handle)."""

from __future__ import annotations

import json
import logging

import msgpack
import pytest

from bfc.common import protocol
from bfc.common import run_protocol as rp
from bfc.common.errors import ProtocolError
from bfc.common.zenoh_sessions import MAX_REQUEST_BYTES
from bfc.coordinator.service import event_queue as module
from bfc.coordinator.service.event_queue import (
    EVENT_KIND,
    EXAMPLE_CHARS,
    EXAMPLES_KEPT,
    MAX_SENDERS,
    EventQueue,
    Rejections,
    kind_of,
    sender_of,
)
from bfc.coordinator.service.events import (
    RUN_ROWS,
    WORK,
    Applied,
    Asked,
    LocalRolled,
    WorkerTokenChanged,
)


class Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


class Store:
    def __init__(self) -> None:
        self.events: list[tuple[str, dict, str | None]] = []

    def add_event(self, kind: str, detail: str = "", worker_id: str | None = None,
                  run_id: int | None = None) -> None:
        self.events.append((kind, json.loads(detail), worker_id))


class Handle:
    """A reply handle that keeps what it was told."""

    def __init__(self) -> None:
        self.refused: list[str] = []
        self.dropped = False

    def reply(self, payload: bytes) -> None:
        self.dropped = True

    def refuse(self, reason: str) -> None:
        self.refused.append(reason)
        self.dropped = True

    def drop(self) -> None:
        self.dropped = True


def query(payload: bytes | None = b"x", kind: str = WORK) -> Asked:
    return Asked(kind, payload, Handle())


def protocol_error(payload: bytes, experiment: str = "e1") -> ProtocolError:
    try:
        protocol.unpack(payload, experiment)
    except ProtocolError as error:
        return error
    raise AssertionError("accepted")


def test_kinds_come_from_the_validators_own_errors() -> None:
    assert kind_of(protocol_error(b"\xc1 garbage")) == "not msgpack"
    assert kind_of(protocol_error(msgpack.packb([1, 2]))) == "not a map"
    assert kind_of(protocol_error(msgpack.packb({"v": 99, "exp": "e1", "type": "x"}))) \
        == "wrong version"
    assert kind_of(protocol_error(protocol.pack("other", "result"))) == "wrong experiment"
    assert kind_of(ProtocolError("unexpected 'ack' on the work key")) == "wrong type"
    assert kind_of(ProtocolError("field 'obs' has dtype 'int8', expected uint8")) == "bad field"
    assert kind_of(ProtocolError("query has no payload")) == "no payload"


def test_the_sender_is_read_when_it_can_be() -> None:
    assert sender_of({"worker_id": "w1"}) == "w1"
    assert sender_of({"member_id": "m1"}) == "m1"
    assert sender_of({"worker_id": 5}) == "unknown"
    assert sender_of(None, protocol.pack("other", "result", worker_id="w2")) == "w2"
    assert sender_of(None, b"\xc1 garbage") == "unknown"
    assert sender_of({"worker_id": "bad\nline\x1b[2J"}) == "bad?line?[2J"


def test_one_row_per_kind_and_sender_when_the_interval_closes() -> None:
    clock, store = Clock(), Store()
    rejections = Rejections(clock, interval=60.0)
    for index in range(10_000):
        sender = "w1" if index % 2 else "unknown"
        rejections.record("bad field", sender, "result", f"field 'obs' number {index}")
        rejections.record("not msgpack", "unknown", "work", "not a msgpack message")
        clock.now += 0.001
    assert rejections.write(store) == 0  # the interval is still open
    clock.now += 60.0
    assert rejections.write(store) == 3
    rows = {(detail["kind"], detail["sender"]): (detail, worker) for _, detail, worker in
            store.events}
    assert all(kind == EVENT_KIND for kind, _, _ in store.events)
    detail, worker = rows[("bad field", "w1")]
    assert detail["count"] == 5000 and detail["keys"] == {"result": 5000} and worker == "w1"
    assert len(detail["examples"]) == EXAMPLES_KEPT
    assert detail["examples"][0] == "result: field 'obs' number 1"
    assert rows[("bad field", "unknown")][1] is None  # no worker id to name
    assert rows[("not msgpack", "unknown")][0]["count"] == 10_000
    assert rejections.total == 20_000
    assert rejections.write(store) == 0  # nothing more until new rejections come


def test_made_up_senders_cannot_multiply_the_rows() -> None:
    clock, store = Clock(), Store()
    rejections = Rejections(clock)
    for index in range(1000):
        rejections.record("bad field", f"w{index}", "result", "x")
    rejections.write(store, final=True)
    assert len(store.events) == MAX_SENDERS + 1
    others = [detail for _, detail, _ in store.events if detail["sender"] == "others"]
    assert others[0]["count"] == 1000 - MAX_SENDERS


def test_examples_are_cut_and_cleaned() -> None:
    clock, store = Clock(), Store()
    rejections = Rejections(clock)
    rejections.record("bad field", "unknown", "result", "a\nb" + "x" * 5000)
    rejections.write(store, final=True)
    example = store.events[0][1]["examples"][0]
    assert len(example) <= EXAMPLE_CHARS + 3 and "\n" not in example


def test_the_log_says_each_new_kind_at_once_then_one_summary_per_interval(
        caplog: pytest.LogCaptureFixture) -> None:
    clock = Clock()
    logger = logging.getLogger("test.rejections")
    rejections = Rejections(clock, interval=60.0, logger=logger)
    with caplog.at_level(logging.WARNING, logger="test.rejections"):
        for _ in range(1000):
            rejections.record("bad field", "w1", "result", "field 'obs'")
            rejections.record("wrong experiment", "w1", "work", "message for experiment 'x'")
        assert len(caplog.records) == 2  # the first of each kind
        clock.now += 61
        rejections.take_rows()
        assert len(caplog.records) == 3
        assert "rejected 2000 message(s)" in caplog.records[-1].getMessage()
        # the same kinds go on: no new line at once, only the next summary
        for _ in range(10):
            rejections.record("bad field", "w1", "result", "field 'obs'")
        assert len(caplog.records) == 3
        clock.now += 61
        rejections.take_rows()
        assert len(caplog.records) == 4
        # a quiet interval later, a kind is new again and said at once
        clock.now += 200
        rejections.take_rows()
        rejections.record("bad field", "w1", "result", "field 'obs'")
        assert len(caplog.records) == 5
        rejections.take_rows(final=True)  # only what was already said: no summary
        assert len(caplog.records) == 5


def test_final_closes_the_open_interval() -> None:
    clock, store = Clock(), Store()
    rejections = Rejections(clock)
    rejections.record("busy", "unknown", "work", "1024 queries were waiting")
    clock.now += 5
    assert rejections.write(store, final=True) == 1
    assert store.events[0][1]["seconds"] == 5.0


def test_the_queue_answers_busy_past_its_bound_and_never_refuses_internal_events() -> None:
    rejections = Rejections(Clock())
    events = EventQueue("e1", rejections, max_queries=3, max_bytes=10**9)
    queries = [query() for _ in range(5)]
    accepted = [events.put_query(asked) for asked in queries]
    assert accepted == [True, True, True, False, False]
    assert queries[4].handle.dropped and queries[4].handle.refused == ["busy"]
    for _ in range(100):  # applies, rollouts and liveliness changes always go in
        events.put(LocalRolled("1:0", None))
        events.put(WorkerTokenChanged("w", False))
        events.put(Applied(None, None, False))
    assert events.qsize() == 303 and events.waiting == 3
    events.get_nowait()  # the loop takes a query: room for one more
    assert events.put_query(query())
    assert rejections.total == 2


def test_the_queue_bounds_the_bytes_waiting_but_lets_one_big_query_in() -> None:
    rejections = Rejections(Clock())
    events = EventQueue("e1", rejections, max_queries=100, max_bytes=1000)
    assert events.put_query(query(b"x" * 5000, RUN_ROWS))  # alone: let in
    assert not events.put_query(query(b"x" * 10, RUN_ROWS))
    events.get_nowait()
    assert events.waiting == 0 and events.waiting_bytes == 0
    assert events.put_query(query(b"x" * 600, RUN_ROWS))
    assert not events.put_query(query(b"x" * 600, RUN_ROWS))


def test_a_payload_over_its_keys_cap_is_refused_on_arrival() -> None:
    """Zenoh's low-pass filter refuses these on the key itself, not on a wildcard key."""
    rejections = Rejections(Clock())
    events = EventQueue("e1", rejections)
    asked = query(b"x" * (MAX_REQUEST_BYTES + 1))
    assert not events.put_query(asked)
    assert asked.handle.refused == ["oversize"]
    assert events.qsize() == 0


def test_freed_memory_is_given_back_after_a_big_query_and_once_a_minute() -> None:
    clock = Clock()
    events = EventQueue("e1", Rejections(clock), clock=clock)
    events.put(LocalRolled("1:0", None))
    assert events.get(timeout=0.1) is not None and events.trims == 0
    events.put_query(query(b"x" * module.BIG_PAYLOAD_BYTES))  # oversize
    events.put(LocalRolled("1:1", None))
    events.get_nowait()  # not while the loop takes a batch of events
    assert events.trims == 0
    events.put(LocalRolled("1:2", None))
    events.get(timeout=0.1)  # back for more: the big one is handled by now
    assert events.trims == 1
    events.put(LocalRolled("1:3", None))
    events.get(timeout=0.1)
    assert events.trims == 1
    events.put_query(query(b"x" * module.BIG_PAYLOAD_BYTES, RUN_ROWS))
    events.put(LocalRolled("1:3", None))
    events.get(timeout=0.1)  # takes the big run rows (and the rollout): nothing handled yet
    events.get_nowait()
    assert events.trims == 1
    events.put(LocalRolled("1:3", None))
    events.get(timeout=0.1)  # the run rows were handled
    assert events.trims == 2
    clock.now += module.TRIM_SECONDS
    events.put(LocalRolled("1:4", None))
    events.get(timeout=0.1)
    assert events.trims == 3


def test_a_huge_refused_value_makes_no_huge_error_text() -> None:
    big = b"\x00" * 2**20
    texts = []
    for body in ({"v": big, "exp": "e1", "type": "run_report"},
                 {"v": 1, "exp": big, "type": "run_report"}):
        texts.append(str(protocol_error(msgpack.packb(body, use_bin_type=True))))
    report = {"v": protocol.PROTOCOL_VERSION, "exp": "e1", "type": "run_report",
              "member_id": "m", "secret": "0" * rp.SECRET_LENGTH, "rate": 0.0, "events": [],
              "runs": [{"status": big}]}
    with pytest.raises(ProtocolError) as refused:
        rp.decode_run_rows_query(msgpack.packb(report, use_bin_type=True), "e1")
    texts.append(str(refused.value))
    assert max(len(text) for text in texts) < 10_000
