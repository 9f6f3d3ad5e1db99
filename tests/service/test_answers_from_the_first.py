"""Answers taken from the first coordinator alone (coordinator/service/member_zenoh_edge.py):
replies sorted by the session that sent them, the first coordinator's id from a client session, and
discovery from the first coordinator's status answer, over fake sessions and replies (the
real processes: tests/end_to_end/test_answers_from_the_coordinator.py)."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import zenoh

from bfc.common import protocol
from bfc.common.errors import ConfigurationError
from bfc.coordinator.service import member_zenoh_edge

FIRST, OTHER = "5d42d94f1e6101f5f7a82cbeb227257d", "8176926900bec1abf2dd05cd743cd4f6"


class Zid:
    """Like zenoh.ZenohId: a value that is its hex string only when asked with str()."""

    def __init__(self, text: str) -> None:
        self.text = text

    def __str__(self) -> str:
        return self.text

    def __eq__(self, other: object) -> bool:  # a ZenohId equals no str
        return isinstance(other, Zid) and other.text == self.text

    __hash__ = None  # type: ignore[assignment]


def reply(zid: str | None, key: str = "bfc/e1/status", payload: bytes | None = None,
          error: bytes | None = None) -> SimpleNamespace:
    sample = None if error is not None else SimpleNamespace(
        key_expr=key, payload=SimpleNamespace(to_bytes=lambda: payload or b""))
    failure = None if error is None else SimpleNamespace(
        payload=SimpleNamespace(to_bytes=lambda: error))
    replier = None if zid is None else SimpleNamespace(zid=Zid(zid), eid=6)
    return SimpleNamespace(ok=sample, err=failure, replier_id=replier)


class Session:
    """A client session's face: its peers and routers, and the replies a get gives."""

    def __init__(self, peers=(FIRST,), routers=(), replies=(), later_peers=None) -> None:
        self.peers, self.routers, self.replies = list(peers), list(routers), list(replies)
        self.later_peers, self.asked = later_peers, []
        self.info = SimpleNamespace(peers_zid=self._peers, routers_zid=lambda: self.routers)

    def _peers(self) -> list[Zid]:
        peers = self.peers
        if self.later_peers is not None:  # the link shows at the second look
            self.peers = self.later_peers
        return [Zid(zid) for zid in peers]

    def get(self, selector, **options):
        self.asked.append((selector, options))
        replies = self.replies.pop(0) if self.replies and isinstance(self.replies[0], list) \
            else self.replies
        return iter(replies)


def test_replies_are_sorted_by_the_session_that_sent_them() -> None:
    mine, others = member_zenoh_edge.sort_replies(
        [reply(OTHER), reply(FIRST), reply(None), reply(FIRST, error=b"refused"), reply(OTHER)],
        FIRST)
    assert [member_zenoh_edge.replier_of(each) for each in mine] == [FIRST, FIRST]
    assert others == 3  # one that does not say whose it is counts as another's


def test_a_zenoh_id_and_its_string_are_the_same_session() -> None:
    mine, others = member_zenoh_edge.sort_replies([reply(FIRST)], Zid(FIRST))  # type: ignore[arg-type]
    assert len(mine) == 1 and others == 0
    assert member_zenoh_edge.replier_of(reply(FIRST)) == FIRST
    assert member_zenoh_edge.replier_of(SimpleNamespace(ok=None, err=None, replier_id=None)) is None


def test_stop_at_first_reads_nothing_after_the_first_coordinators_reply() -> None:
    def replies():
        yield reply(OTHER)
        yield reply(FIRST)
        raise AssertionError("read past the first coordinator's reply")

    mine, others = member_zenoh_edge.sort_replies(replies(), FIRST, stop_at_first=True)
    assert len(mine) == 1 and others == 1


def test_answers_from_asks_every_queryable_unconsolidated_and_keeps_the_first_ok_ones() -> None:
    session = Session(replies=[reply(OTHER, payload=b"fake"), reply(FIRST, payload=b"real"),
                               reply(FIRST, error=b"Timeout")])
    samples, others = member_zenoh_edge.answers_from(session, FIRST, "bfc/*/status", payload=b"p",
                                             timeout=1.5)
    assert [sample.payload.to_bytes() for sample in samples] == [b"real"] and others == 1
    selector, options = session.asked[0]
    assert selector == "bfc/*/status" and options["payload"] == b"p"
    assert options["timeout"] == 1.5
    assert options["target"] == zenoh.QueryTarget.ALL
    assert options["consolidation"] == zenoh.ConsolidationMode.NONE


def test_the_first_coordinator_is_the_client_sessions_one_peer() -> None:
    assert member_zenoh_edge.first_coordinator_id(Session(), "tcp/h:1") == FIRST
    late = Session(peers=[], later_peers=[FIRST])
    assert member_zenoh_edge.first_coordinator_id(late, "tcp/h:1", wait=1.0) == FIRST


@pytest.mark.parametrize("session, message", [
    (Session(peers=[]), "did not show within 0.05 s"),
    (Session(peers=[], routers=[OTHER]), "is a Zenoh router"),
    (Session(peers=[FIRST, OTHER]), "2 Zenoh peers"),
])
def test_no_first_coordinator_is_a_clear_error(session: Session, message: str) -> None:
    with pytest.raises(ConfigurationError, match=message) as error:
        member_zenoh_edge.first_coordinator_id(session, "tcp/h:1", wait=0.05)
    assert "tcp/h:1" in str(error.value)


def status(experiment: str) -> bytes:
    return protocol.pack(experiment, "status", runs=[], workers=0, local_threads=1)


@pytest.mark.parametrize("key, payload, expected", [
    ("bfc/e1/status", status("e1"), "e1"),
    ("bfc/e1/status", status("e2"), None),  # the key and the body disagree
    ("bfc/e1/status", protocol.pack("e1", "idle"), None),
    ("bfc/e1/status", b"\xc1garbage", None),
    ("bfc/e1/coordinator", status("e1"), None),
    ("bfc//status", status(""), None),
    ("bfc/e1/status/x", status("e1"), None),
])
def test_status_experiment(key: str, payload: bytes, expected: str | None) -> None:
    assert member_zenoh_edge.status_experiment(key, payload) == expected


def test_discovery_takes_the_first_coordinators_experiment_whatever_others_answer() -> None:
    session = Session(replies=[
        reply(OTHER, "bfc/fake/status", status("fake")),
        reply(OTHER, "bfc/e1/status", status("e1")),
        reply(FIRST, "bfc/e1/status", status("e1")),
        reply(FIRST, "bfc/e1/status", b"not msgpack"),
    ])
    assert member_zenoh_edge.find_experiment(session, "tcp/h:1", timeout=1.0) == "e1"


def test_discovery_asks_again_until_the_first_coordinator_answers() -> None:
    session = Session(replies=[[reply(OTHER, "bfc/fake/status", status("fake"))],
                               [reply(FIRST, "bfc/e1/status", status("e1"))]])
    assert member_zenoh_edge.find_experiment(session, "tcp/h:1", timeout=5.0) == "e1"
    assert len(session.asked) == 2


def test_discovery_with_only_other_sessions_answering_finds_no_experiment() -> None:
    session = Session(replies=[reply(OTHER, "bfc/fake/status", status("fake")),
                               reply(FIRST, "bfc/e1/status", error=b"busy")])
    with pytest.raises(ConfigurationError, match="no coordinator serves an experiment at tcp/h:1"):
        member_zenoh_edge.find_experiment(session, "tcp/h:1", timeout=0.5)


def test_discovery_of_several_experiments_from_the_first_coordinator_asks_to_choose() -> None:
    session = Session(replies=[reply(FIRST, "bfc/e1/status", status("e1")),
                               reply(FIRST, "bfc/e2/status", status("e2"))])
    with pytest.raises(ConfigurationError, match=r"several experiments at tcp/h:1 \(e1, e2\)"):
        member_zenoh_edge.find_experiment(session, "tcp/h:1", timeout=1.0)
