"""Dispatch and RunLending driven with plain messages and fake reply handles: no Zenoh, no
processes. What the Zenoh edge (coordinator/service/zenoh_edge.py) hands the loop is an
``Asked`` (the key's role, the payload bytes, a reply handle); these tests hand the same."""

from __future__ import annotations

from pathlib import Path

import pytest

from bfc.common import protocol
from bfc.common import run_protocol as rp
from bfc.common.batch_rollout import roll_out
from bfc.common.numba_cache import kernel_version
from bfc.coordinator.run import Run
from bfc.coordinator.run_records import RunConfig
from bfc.coordinator.service.dispatch import MAX_FAILURES_PER_BATCH, Dispatch
from bfc.coordinator.service.events import (
    RESULT,
    RUN_JOIN,
    RUN_LEASE,
    RUN_ROWS,
    WORK,
    Asked,
    Prepared,
)
from bfc.coordinator.service.run_lending import RunLending
from bfc.coordinator.service.scheduler import Scheduler
from bfc.coordinator.service.settings import ServiceSettings
from tests.support.lending import lending_over_one_run

EXPERIMENT = "eplain"
CONFIG = RunConfig("stepwise", 11, 0, 20, 3)


class Handle:
    """A reply handle that keeps the one answer a query gets."""

    def __init__(self) -> None:
        self.replies: list[bytes] = []
        self.refusals: list[str] = []
        self.dropped = False

    def reply(self, payload: bytes) -> None:
        self.replies.append(payload)

    def refuse(self, reason: str) -> None:
        self.refusals.append(reason)

    def drop(self) -> None:
        self.dropped = True

    def answer(self) -> dict:
        assert len(self.replies) == 1 and not self.refusals, (self.replies, self.refusals)
        return protocol.unpack(self.replies[0], EXPERIMENT)


def asked(kind: str, payload: bytes | None) -> Asked:
    return Asked(kind, payload, Handle())


class Events:
    """The part of a store that Dispatch writes: events and statuses."""

    def __init__(self) -> None:
        self.events: list[tuple[str, str]] = []

    def add_event(self, kind: str, detail: str = "", worker_id: str | None = None,
                  run_id: int | None = None) -> None:
        self.events.append((kind, detail))


class Harness:
    def __init__(self) -> None:
        self.store = Events()
        self.failed: list[tuple[Run, str]] = []
        self.scheduler = Scheduler(30.0)
        self.dispatch = Dispatch(EXPERIMENT, ServiceSettings(probation_results=0,
                                                              spot_check_fraction=0.0),
                                 self.scheduler, self.store, lambda event: None, lambda: None,
                                 lambda run, detail: self.failed.append((run, detail)))
        self.run = Run(1, CONFIG)
        self.batch = self.run.next_batch()
        self.scheduler.submit(self.batch.batch_id, Prepared(self.run, self.batch))

    def ask_for_work(self, worker_id: str, kernel: str | None = None) -> Asked:
        query = asked(WORK, protocol.encode_work_request(EXPERIMENT, worker_id,
                                                        kernel or kernel_version()))
        self.dispatch.hold(query, arrived=0.0)
        self.dispatch.answer_waiting(now=0.0)
        return query

    def send(self, payload: bytes) -> Handle:
        query = asked(RESULT, payload)
        self.accepted = self.dispatch.receive_result(query)
        return query.handle


def test_a_batch_goes_to_a_live_worker_and_only_its_result_is_accepted() -> None:
    harness = Harness()
    harness.dispatch.token_changed("w1", present=True)
    query = harness.ask_for_work("w1")
    body = query.handle.answer()
    assert body["type"] == "batch" and body["batch_id"] == harness.batch.batch_id
    token = protocol.decode_assignment_token(body)
    trajectories = roll_out(protocol.decode_batch(body))

    # another worker, or the holder with a guessed token: acknowledged, not accepted
    for worker_id, guessed in (("w2", token), ("w1", "0" * 32)):
        handle = harness.send(protocol.encode_result(EXPERIMENT, worker_id,
                                                     harness.batch.batch_id, guessed,
                                                     trajectories, 0.1))
        assert handle.answer()["accepted"] is False and harness.accepted is None
    assert harness.dispatch.dropped.not_assigned == 2

    handle = harness.send(protocol.encode_result(EXPERIMENT, "w1", harness.batch.batch_id,
                                                 token, trajectories, 0.1))
    answer = handle.answer()
    assert (answer["type"], answer["accepted"], answer["reason"]) == ("ack", True, "accepted")
    assert harness.accepted.run is harness.run and harness.accepted.worker_id == "w1"
    assert (harness.accepted.trajectories.obs == trajectories.obs).all()
    assert harness.scheduler.outstanding() == 0


def test_a_worker_without_a_token_or_with_other_code_is_refused() -> None:
    harness = Harness()
    query = harness.ask_for_work("w1")  # no liveliness token: held until hold_seconds
    assert not query.handle.replies
    harness.dispatch.answer_waiting(now=ServiceSettings().hold_seconds)
    assert "no liveliness token" in query.handle.answer()["reason"]

    harness.dispatch.token_changed("w1", present=True)
    other = harness.ask_for_work("w1", kernel="0" * 16)
    assert other.handle.answer()["type"] == "refused"
    assert harness.scheduler.queued() == 1  # nothing was handed out


@pytest.mark.parametrize("payload, kind", [
    (None, "no payload"),
    (b"\xc1 garbage", "not msgpack"),
    (protocol.pack("other", "work_request", worker_id="w1", kernel="k"), "wrong experiment"),
    (protocol.pack(EXPERIMENT, "result", worker_id="w1"), "wrong type"),
])
def test_a_bad_work_query_is_refused_and_counted(payload: bytes | None, kind: str) -> None:
    harness = Harness()
    query = asked(WORK, payload)
    harness.dispatch.hold(query, arrived=0.0)
    assert len(query.handle.refusals) == 1 and not query.handle.replies
    assert harness.dispatch.rejections.total == 1
    [row] = harness.dispatch.rejections.take_rows(final=True)
    assert f'"kind": "{kind}"' in row.detail


def test_failures_from_enough_workers_fail_the_run_once() -> None:
    harness = Harness()
    for index in range(MAX_FAILURES_PER_BATCH):
        worker_id = f"w{index}"
        harness.dispatch.token_changed(worker_id, present=True)
        body = harness.ask_for_work(worker_id).handle.answer()
        token = protocol.decode_assignment_token(body)
        handle = harness.send(protocol.encode_failure(EXPERIMENT, worker_id,
                                                      harness.batch.batch_id, token, "boom"))
        assert handle.answer()["reason"] == "failure recorded"
    [(run, detail)] = harness.failed
    assert run is harness.run and "failed on 3 worker(s)" in detail
    assert harness.scheduler.outstanding() == 0


def test_a_lost_worker_token_hands_its_batch_out_again() -> None:
    harness = Harness()
    harness.dispatch.token_changed("w1", present=True)
    harness.ask_for_work("w1").handle.answer()
    assert harness.scheduler.queued() == 0
    harness.dispatch.token_changed("w1", present=False)
    assert harness.scheduler.queued() == 1
    assert [kind for kind, _ in harness.store.events] == ["worker_joined", "worker_lost"]


@pytest.fixture
def lending(tmp_path: Path) -> RunLending:
    return lending_over_one_run(tmp_path, EXPERIMENT, CONFIG)


def test_a_member_joins_leases_and_is_refused_with_a_wrong_secret(lending: RunLending) -> None:
    join = asked(RUN_JOIN, rp.encode_join(EXPERIMENT, "host-1"))
    lending.answer_join(join)
    member_id, secret = rp.decode_joined(join.handle.answer())
    lending.member_changed(member_id, present=True)

    lease = asked(RUN_LEASE, rp.encode_lease_request(EXPERIMENT, member_id, secret, 1))
    lending.answer_lease(lease)
    [leased], finished = rp.decode_lease(lease.handle.answer())
    assert leased.run_id == 1 and not finished

    wrong = asked(RUN_ROWS, rp.encode_run_rows(EXPERIMENT, member_id, 1.0,
                                               [rp.RunRows(1, leased.lease)], [],
                                               secret="f" * rp.SECRET_LENGTH))
    lending.receive_run_rows(wrong)
    assert "secret is wrong" in wrong.handle.refusals[0] and not wrong.handle.replies
    assert lending.rejections.total == 1

    rows = asked(RUN_ROWS, rp.encode_run_rows(EXPERIMENT, member_id, 1.0,
                                              [rp.RunRows(1, leased.lease)], [], secret=secret))
    lending.receive_run_rows(rows)
    assert rows.handle.answer()["refused"] == []

    lending.member_changed(member_id, present=False)  # its run goes back to the queue
    assert lending.leases.state_of(1) == "waiting"
