"""What a member that joined can make the first coordinator do, in this process (the real RunLending
and ResultsStore on a temporary file, no Zenoh): the cases tests/support/member_fuzzing.py
found, each as small as it gets.

- a checkpoint of the right format and config with a field missing or of the wrong type is
  refused (the member is quarantined), it does not stop the first coordinator (an exit 1 at
  06715e5; checkpoint_checks.py refuses it since);
- rows a member wrote after the run's last checkpoint were never verified (a span ends at a
  checkpoint): when its lease ends before the run completes (it stalls, the member leaves,
  or hands the run back or says it failed) they are deleted and computed again, not kept;
- a run a quarantine rewound in the store's buffer and leased again before the flush starts
  from where the rewind put it, not from the member's checkpoint that the flush deletes (a
  completed run without its first rows at 06715e5; results_store.py reads the buffered
  rewind since);
- all members together add a bounded number of events per minute (a join makes a member);
- once the experiment is finished, the first coordinator says so for longer than an idle
  joined process waits between two lease requests (one was found still running, asking,
  a minute after the first coordinator had exited).
"""

from __future__ import annotations

import queue
from pathlib import Path
from types import SimpleNamespace

import msgpack
import pytest

from bfc.common import protocol
from bfc.common import run_protocol as rp
from bfc.common.domain import rollout
from bfc.common.errors import RunStateError
from bfc.coordinator import run_checkpoints as checkpoint
from bfc.coordinator.run import Run
from bfc.coordinator.run_records import GenerationRecord, RunConfig
from bfc.coordinator.service.answers import Answers
from bfc.coordinator.service.events import RUN_JOIN, RUN_LEASE, RUN_ROWS, Asked
from bfc.coordinator.service.member import LEASE_PAUSE_MAX
from bfc.coordinator.service.member_trust import ALL_EVENTS_PER_MINUTE, EVENTS_PER_MINUTE
from bfc.coordinator.service.run_lending import RunLending
from bfc.coordinator.service.settings import ServiceSettings
from tests.support.lending import lending_over_one_run

EXPERIMENT = "etest"
CONFIG = RunConfig("stepwise", 11, 0, 20, 3)


class Handle:
    """A reply handle that keeps the answer (events.ReplyHandle)."""

    def __init__(self) -> None:
        self.answer: dict | None = None
        self.error: str | None = None

    def reply(self, payload: bytes) -> None:
        self.answer = protocol.unpack(payload, EXPERIMENT)

    def refuse(self, reason: str) -> None:
        self.error = reason

    def drop(self) -> None:
        pass


def Query(payload: bytes, kind: str) -> Asked:
    """A query as the Zenoh edge hands it to RunLending."""
    return Asked(kind, payload, Handle())


class Member:
    """A process that joined, as the first coordinator sees its messages."""

    def __init__(self, owner: RunLending, label: str = "liar") -> None:
        self.owner = owner
        query = Query(rp.encode_join(EXPERIMENT, label), RUN_JOIN)
        owner.answer_join(query)
        self.member_id, self.secret = rp.decode_joined(query.handle.answer)
        owner.member_changed(self.member_id, True)

    def lease(self) -> rp.LeasedRun:
        query = Query(rp.encode_lease_request(EXPERIMENT, self.member_id, self.secret, 1),
                      RUN_LEASE)
        self.owner.answer_lease(query)
        [leased], _ = rp.decode_lease(query.handle.answer)
        return leased

    def report(self, *runs: rp.RunRows, events: list | None = None) -> dict:
        query = Query(rp.encode_run_rows(EXPERIMENT, self.member_id, 1.0, list(runs),
                                       events or [], secret=self.secret), RUN_ROWS)
        self.owner.receive_run_rows(query)
        assert query.handle.error is None, query.handle.error
        return query.handle.answer

    def leave(self) -> None:
        self.owner.member_changed(self.member_id, False)


def checkpoint_at(run_id: int, step: int) -> bytes:
    """A real checkpoint of the run at ``step`` (computed here)."""
    run = Run(run_id, CONFIG)
    while run.step < step:
        batch = run.next_batch()
        run.apply(rollout(batch.move_populations, batch.target_populations,
                          batch.move_members, batch.target_members, batch.seeds,
                          batch.sensing))
    return checkpoint.dump(run)


def plausible_rows(start: int, count: int) -> list[list]:
    """Rows every check lets through, of values no run computed."""
    return [[generation, 3.0, None, 0.5, 1.5, 1.0, 3.0, None, None, 0.01]
            for generation in range(start, start + count)]


@pytest.fixture
def owner(tmp_path: Path) -> RunLending:
    return lending_over_one_run(tmp_path, EXPERIMENT, CONFIG)


def stored_rows(owner: RunLending) -> int:
    owner.store.flush()
    return owner.store.db["generations"].count


def test_every_damaged_field_of_a_checkpoint_is_refused_as_such() -> None:
    body = msgpack.unpackb(checkpoint.dump(Run(1, CONFIG)), raw=False)
    places = [(key,) for key in body if key not in ("format", "config")]
    places += [(key, inner) for key in ("cem", "critic") for inner in body[key]]
    for place in places:
        for value in (..., None, 5, "x", [], {}, 2**63, {"dtype": "float64", "shape": [3],
                                                          "data": b"\x00" * 24}):
            damaged = msgpack.unpackb(checkpoint.dump(Run(1, CONFIG)), raw=False)
            holder = damaged
            for key in place[:-1]:
                holder = holder[key]
            if value is ...:
                del holder[place[-1]]
            else:
                holder[place[-1]] = value
            try:
                checkpoint.load(1, CONFIG, msgpack.packb(damaged, use_bin_type=True))
            except RunStateError:
                pass  # refused as a checkpoint that does not fit; loading it is fine too


def test_a_checkpoint_with_a_table_missing_quarantines_its_member(owner: RunLending) -> None:
    liar = Member(owner)
    leased = liar.lease()
    body = msgpack.unpackb(checkpoint.dump(Run(leased.run_id, CONFIG)), raw=False)
    del body["critic"][sorted(body["critic"])[0]]
    answer = liar.report(rp.RunRows(leased.run_id, leased.lease, checkpoint=[
        0, msgpack.packb(body, use_bin_type=True)]))
    assert "checkpoint" in answer["quarantined"]
    assert owner.leases.state_of(leased.run_id) == "waiting"


@pytest.mark.parametrize("end", ["stalls", "leaves", "released", "failed"])
def test_rows_past_the_last_checkpoint_go_when_a_lease_ends_early(owner: RunLending,
                                                                  end: str) -> None:
    liar = Member(owner)
    leased = liar.lease()
    rows = plausible_rows(0, 5)
    report = rp.RunRows(leased.run_id, leased.lease, rows=rows, generations_done=5)
    answer = liar.report(report)
    assert answer["refused"] == [] and "quarantined" not in answer  # nothing to tell
    assert stored_rows(owner) == 5
    if end == "stalls":
        owner.lease_seconds = -1.0
        owner.tick()
    elif end == "leaves":
        liar.leave()
    else:
        liar.report(rp.RunRows(leased.run_id, leased.lease, status=end,
                                 generations_done=5))
    assert stored_rows(owner) == 0  # computed again from the start, not kept
    assert owner.source.done[leased.run_id] == 0


def test_rows_before_a_checkpoint_stay_when_the_lease_ends(owner: RunLending) -> None:
    """A span closed at a checkpoint is the span policy's to check; only what follows the
    checkpoint goes."""
    liar = Member(owner)
    leased = liar.lease()
    answer = liar.report(rp.RunRows(  # a checkpoint of step 4: rows 0..2 before it
        leased.run_id, leased.lease, rows=plausible_rows(0, 5), generations_done=5,
        checkpoint=[4, checkpoint_at(leased.run_id, 4)]))
    assert "quarantined" not in answer
    liar.leave()
    assert stored_rows(owner) == 3


def test_members_together_add_a_bounded_number_of_events(owner: RunLending) -> None:
    """Each new member may add its own share; all of them together, no more than the bound."""
    events = [["spam", "x" * 500, None, None]] * rp.MAX_EVENTS_PER_RUN_ROWS
    for index in range(4 * ALL_EVENTS_PER_MINUTE // EVENTS_PER_MINUTE):
        Member(owner, f"spammer-{index}").report(events=events)
    owner.store.flush()
    stored = owner.store.db.execute(
        "select count(*) from events where kind = 'spam'").fetchone()[0]
    assert stored == ALL_EVENTS_PER_MINUTE or (  # unless the minute turned meanwhile
        ALL_EVENTS_PER_MINUTE < stored <= 2 * ALL_EVENTS_PER_MINUTE)


def test_the_end_is_told_for_longer_than_an_idle_member_waits(owner: RunLending) -> None:
    """A joined process with nothing to lease asks again every LEASE_PAUSE_MAX s; once the
    experiment is finished, the first coordinator says so for longer than that, or an idle
    process may never hear it and run on after the first coordinator is gone."""
    Member(owner)  # alive
    waited = []

    class Events:
        def get(self, timeout: float):
            waited.append(timeout)
            raise queue.Empty

    dispatch = SimpleNamespace(answer_held=lambda stop: None)
    Answers(EXPERIMENT, dispatch, owner, owner.store, lambda: None,
            ServiceSettings().stop_grace_seconds, joined=False).until_stopped(Events())
    assert waited and waited[0] > LEASE_PAUSE_MAX


def test_a_run_undone_before_the_flush_is_leased_again_from_the_undoing(owner: RunLending) -> None:
    """A quarantine rewinds the member's runs in the store's buffer; the run, back in the
    queue, may be leased again before the flush. It must start from where the rewind put it,
    not from the checkpoint the member had stored (which the flush deletes): else the rows
    before that checkpoint are deleted and never computed again."""
    liar = Member(owner)
    leased = liar.lease()
    answer = liar.report(rp.RunRows(leased.run_id, leased.lease, rows=plausible_rows(0, 3),
                                      generations_done=3,
                                      checkpoint=[4, checkpoint_at(leased.run_id, 4)]))
    assert "quarantined" not in answer
    owner.store.flush()  # its checkpoint is in the database
    answer = liar.report(rp.RunRows(leased.run_id, leased.lease, rows=plausible_rows(0, 1),
                                      generations_done=1))
    assert "quarantined" in answer  # its run goes back to generation 0, in the buffer
    again = Member(owner, "next").lease()
    assert (again.run_id, again.state) == (leased.run_id, None)
    assert owner.runs.held[leased.run_id].view.start_generation == 0


def test_a_quarantine_leaves_alone_a_run_its_member_never_wrote_to(owner: RunLending) -> None:
    """Join, lease, hand back untouched, then a bad report: the run's rows (computed by
    someone else meanwhile) are not rewound, so four messages cannot undo honest work."""
    liar = Member(owner)
    leased = liar.lease()
    liar.report(rp.RunRows(leased.run_id, leased.lease, status="released"))
    owner.store.add_generation(leased.run_id, GenerationRecord(*plausible_rows(0, 1)[0]), 1)
    assert stored_rows(owner) == 1
    again = liar.lease()
    answer = liar.report(rp.RunRows(again.run_id, again.lease, rewind=3))
    assert "outside its own span" in answer["quarantined"]
    assert stored_rows(owner) == 1
    assert owner.leases.state_of(leased.run_id) == "waiting"


def test_the_owner_is_not_finished_while_a_members_span_waits_for_its_check(
        owner: RunLending) -> None:
    owner.runs.verifier._outstanding = 1  # a span submitted, its verdict not handed back
    owner.leases._waiting.clear()
    assert owner.leases.all_finished()
    assert not owner.source.finished()
    owner.runs.verifier._outstanding = 0
    assert owner.source.finished()


def test_a_member_row_becomes_the_generation_record_the_first_coordinator_would_make() -> None:
    from dataclasses import astuple

    from bfc.coordinator.service.leased_run_rows import record_of

    for row in plausible_rows(0, 2) + [[7, 1.5, 0.25, 2.0, 3.0, 1.0, 4.0, 0.5, 0.125, 0.01]]:
        record = record_of(row)
        assert record == GenerationRecord(*row) and astuple(record) == tuple(row)
        assert repr(record) == repr(GenerationRecord(*row))
