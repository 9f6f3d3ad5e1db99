"""What a member that joined can make the first coordinator do, in this process (the real Owner
and ResultsStore on a temporary file, no Zenoh): the cases tests/support/member_fuzzing.py
found, each as small as it gets.

- a checkpoint of the right format and config with a field missing or of the wrong type is
  refused (the member is quarantined), it does not stop the first coordinator (fixed on main
  by checkpoint_checks.py while the fuzz found it: an exit 1 at 06715e5).
"""

from __future__ import annotations

from pathlib import Path

import msgpack
import pytest
import zenoh

from bfc.common import protocol
from bfc.common import run_protocol as rp
from bfc.common.errors import RunStateError
from bfc.coordinator.records import RunConfig
from bfc.coordinator.run import Run
from bfc.coordinator.service.owner import Owner, OwnerSource
from bfc.coordinator.service.span_checks import SpanPolicy
from bfc.coordinator.store import checkpoint
from bfc.coordinator.store.results_store import ResultsStore, open_database

EXPERIMENT = "etest"
CONFIG = RunConfig("stepwise", 11, 0, 20, 3)


class Payload:
    def __init__(self, data: bytes) -> None:
        self.data = data

    def to_bytes(self) -> bytes:
        return self.data

    def __len__(self) -> int:
        return len(self.data)


class Query:
    """What Owner uses of a zenoh.Query."""

    def __init__(self, payload: bytes) -> None:
        self.payload = Payload(payload)
        self.answer: dict | None = None
        self.error: dict | None = None

    def reply(self, key: str, payload: bytes) -> None:
        self.answer = protocol.unpack(payload, EXPERIMENT)

    def reply_err(self, payload: bytes) -> None:
        self.error = protocol.unpack(payload, EXPERIMENT)

    def drop(self) -> None:
        pass


class Member:
    """A process that joined, as the first coordinator sees its messages."""

    def __init__(self, owner: Owner, label: str = "liar") -> None:
        self.owner = owner
        query = Query(rp.encode_join(EXPERIMENT, label))
        owner.answer_join(query)
        self.member_id, self.secret = rp.decode_joined(query.answer)
        owner.member_changed(rp.key_member(EXPERIMENT, self.member_id), zenoh.SampleKind.PUT)

    def lease(self) -> rp.LeasedRun:
        query = Query(rp.encode_lease_request(EXPERIMENT, self.member_id, self.secret, 1))
        self.owner.answer_lease(query)
        [leased], _ = rp.decode_lease(query.answer)
        return leased

    def report(self, *runs: rp.RunReport, events: list | None = None) -> dict:
        query = Query(rp.encode_report(EXPERIMENT, self.member_id, 1.0, list(runs),
                                       events or [], secret=self.secret))
        self.owner.receive_report(query)
        assert query.error is None, query.error
        return query.answer

    def leave(self) -> None:
        self.owner.member_changed(rp.key_member(EXPERIMENT, self.member_id),
                                  zenoh.SampleKind.DELETE)


@pytest.fixture
def owner(tmp_path: Path) -> Owner:
    store = ResultsStore(open_database(tmp_path / "results.db"), EXPERIMENT)
    store.create_experiment("test", "0", "host")
    run_ids = store.create_runs([(CONFIG, "published")], "0")
    store.flush()
    # no span is checked: what is undone here is undone without a verdict
    return Owner(EXPERIMENT, OwnerSource(store, run_ids), store, SpanPolicy(0, 0.0))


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


def test_a_checkpoint_with_a_table_missing_quarantines_its_member(owner: Owner) -> None:
    liar = Member(owner)
    leased = liar.lease()
    body = msgpack.unpackb(checkpoint.dump(Run(leased.run_id, CONFIG)), raw=False)
    del body["critic"][sorted(body["critic"])[0]]
    answer = liar.report(rp.RunReport(leased.run_id, leased.lease, checkpoint=[
        0, msgpack.packb(body, use_bin_type=True)]))
    assert "checkpoint" in answer["quarantined"]
    assert owner.leases.state_of(leased.run_id) == "waiting"
