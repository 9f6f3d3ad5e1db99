"""The first coordinator's queue of runs and the scale-out messages (pure parts)."""

from __future__ import annotations

import msgpack
import pytest

from bfc.common import protocol
from bfc.common import run_protocol as rp
from bfc.common.errors import ProtocolError
from bfc.coordinator.service.run_leases import RunLeases


def test_runs_are_leased_in_order_and_only_their_holder_may_report() -> None:
    leases = RunLeases([3, 1, 2])
    first = leases.lease("a", 2)
    assert [run_id for run_id, _ in first] == [1, 2]
    (run_id, token), _ = first
    assert leases.holds("a", 1, token)
    assert not leases.holds("b", 1, token)
    assert not leases.holds("a", 1, "guessed")
    assert leases.lease("b", 5)[0][0] == 3 and leases.waiting() == 0


def test_a_lost_member_sends_its_runs_back_to_the_front() -> None:
    leases = RunLeases([1, 2, 3, 4])
    old = dict(leases.lease("a", 2))
    leases.lease("b", 1)
    assert leases.member_lost("a") == [1, 2]
    assert not leases.holds("a", 1, old[1])
    again = leases.lease("c", 3)
    assert [run_id for run_id, _ in again] == [1, 2, 4]
    assert again[0][1] != old[1]  # a new lease, a new token
    assert leases.held_by() == {"b": [3], "c": [1, 2, 4]}


def test_finished_runs_leave_and_the_queue_knows_when_all_are_done() -> None:
    leases = RunLeases([1, 2])
    for run_id, _ in leases.lease("a", 2):
        assert not leases.all_finished()
        leases.finish(run_id)
    assert leases.all_finished()
    leases.release(1)  # a finished run is never handed back
    assert leases.all_finished()


def _report_body(**changes) -> dict:
    row = [0, 1.0, None, 0.5, 0.9, 1.0, 2.0, None, None, 0.001]
    run = {"run_id": 1, "lease": "t", "status": "running", "generations_done": 1,
           "rows": [row], "evaluation": None, "checkpoint": [1, b"state"]}
    run.update(changes)
    payload = rp.encode_run_rows("e1", "m1", 10.0, [rp.RunRows(**{
        "run_id": run["run_id"], "lease": run["lease"], "status": run["status"],
        "generations_done": run["generations_done"], "rows": run["rows"],
        "evaluation": run["evaluation"], "checkpoint": run["checkpoint"]})], [])
    return protocol.unpack(payload, "e1")


def _decoded(body: dict) -> rp.RunRowsMessage:
    return rp.decode_run_rows_query(msgpack.packb(body, use_bin_type=True), "e1")


def test_run_rows_round_trip() -> None:
    message = _decoded(_report_body())
    (report,) = message.runs
    assert (message.member_id, message.rate, report.run_id, report.checkpoint,
            message.events) == ("m1", 10.0, 1, [1, b"state"], [])
    assert report.rows[0][1] == 1.0


@pytest.mark.parametrize("changes, message", [
    ({"status": "done"}, "status"),
    ({"rows": [[0, 1.0]]}, "row must be"),
    ({"rows": [[0, "1", None, 0.5, 0.9, 1.0, 2.0, None, None, 0.0]]}, "score"),
    ({"rows": [[-1, 1.0, None, 0.5, 0.9, 1.0, 2.0, None, None, 0.0]]}, "generation"),
    ({"evaluation": [3, 1.0]}, "evaluation"),
    ({"checkpoint": [1, "text"]}, "checkpoint"),
    ({"run_id": -4}, "run_id"),
])
def test_malformed_run_rows_are_refused(changes: dict, message: str) -> None:
    with pytest.raises(ProtocolError, match=message):
        _decoded(_report_body(**changes))
