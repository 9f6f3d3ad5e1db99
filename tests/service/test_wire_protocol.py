"""The wire protocol: round trips, golden bytes, and rejection of bad messages."""

from __future__ import annotations

import hashlib

import msgpack
import numpy as np
import pytest

from bfc.common import protocol
from bfc.common.errors import ProtocolError
from bfc.common.trajectories import Trajectories

LEASE = "aaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaa"  # an assignment token (wire field ``lease``)

EXP = "etest"


def small_batch(episodes: int = 3, members: int = 2) -> protocol.Batch:
    rng = np.random.default_rng(0)
    move = rng.dirichlet(np.ones(5), size=(4, members, 80)).astype(np.float32)
    target = rng.dirichlet(np.ones(4), size=(4, members, 80)).astype(np.float32)
    indices = rng.integers(0, members, size=(episodes, 4)).astype(np.int64)
    return protocol.Batch("7:3", 1, move, target, indices, indices[::-1].copy(),
                          np.arange(episodes, dtype=np.uint64))


def small_trajectories(episodes: int = 3) -> Trajectories:
    rng = np.random.default_rng(1)
    shape = (episodes, 4, 100)
    return Trajectories(
        obs=rng.integers(0, 80, size=shape, dtype=np.uint8),
        moves=rng.integers(0, 5, size=shape, dtype=np.uint8),
        targets=rng.integers(0, 4, size=shape, dtype=np.uint8),
        rewards=rng.integers(0, 3, size=(episodes, 100), dtype=np.uint8),
    )


def test_batch_round_trip() -> None:
    batch = small_batch()
    body = protocol.unpack(protocol.encode_batch(EXP, batch, LEASE), EXP)
    decoded = protocol.decode_batch(body)
    assert decoded.batch_id == batch.batch_id and decoded.sensing == 1
    for name in ("move_populations", "target_populations", "move_members", "target_members",
                 "seeds"):
        np.testing.assert_array_equal(getattr(decoded, name), getattr(batch, name))


def _decoded(body: dict, episodes: int) -> Trajectories:
    """What the coordinator makes of a result body for a batch of ``episodes`` episodes."""
    result = protocol.decode_result_query(msgpack.packb(body, use_bin_type=True), EXP)
    assert isinstance(result, protocol.Result)
    return result.trajectories_for(episodes)


def test_result_round_trip() -> None:
    trajectories = small_trajectories()
    payload = protocol.encode_result(EXP, "w1", "7:3", LEASE, trajectories, 0.25)
    result = protocol.decode_result_query(payload, EXP)
    assert (result.worker_id, result.batch_id, result.token, result.compute_seconds) \
        == ("w1", "7:3", LEASE, 0.25)
    decoded = result.trajectories_for(3)
    np.testing.assert_array_equal(decoded.obs, trajectories.obs)
    np.testing.assert_array_equal(decoded.rewards, trajectories.rewards)
    assert decoded.obs.flags.writeable  # numba's kernels are compiled for writable buffers


def test_a_failure_and_a_work_request_are_decoded_once() -> None:
    failure = protocol.decode_result_query(
        protocol.encode_failure(EXP, "w1", "7:3", LEASE, "x" * 3000), EXP)
    assert failure == protocol.Failure("w1", "7:3", LEASE, "x" * 2000)
    request = protocol.decode_work_query(protocol.encode_work_request(EXP, "w1", "k1"), EXP)
    assert request == protocol.WorkRequest("w1", "k1")
    with pytest.raises(ProtocolError, match="unexpected 'work_request' on the result key"):
        protocol.decode_result_query(protocol.encode_work_request(EXP, "w1", "k1"), EXP)
    with pytest.raises(ProtocolError, match="query has no payload"):
        protocol.decode_work_query(None, EXP)


def test_a_result_of_another_batch_size_is_refused_by_the_batch_check() -> None:
    payload = protocol.encode_result(EXP, "w1", "7:3", LEASE, small_trajectories(), 0.25)
    result = protocol.decode_result_query(payload, EXP)
    with pytest.raises(ProtocolError, match="field 'obs' has shape"):
        result.trajectories_for(4)


def test_golden_result_message_is_stable() -> None:
    """The bytes of a fixed message pin the wire format: a change here is a protocol change
    and needs a PROTOCOL_VERSION bump."""
    payload = protocol.encode_result(EXP, "w1", "7:3", LEASE, small_trajectories(2), 0.5)
    assert protocol.PROTOCOL_VERSION == 3  # 2: lease tokens, the kernel digest; 3: member join
    assert hashlib.sha256(payload).hexdigest()[:16] == GOLDEN_RESULT_SHA256_PREFIX


GOLDEN_RESULT_SHA256_PREFIX = "03c2e8ae4e31ce99"


@pytest.mark.parametrize(
    "payload, message",
    [
        (b"\xc1garbage", "msgpack"),
        (msgpack.packb([1, 2, 3]), "not a map"),
        (msgpack.packb({"v": 99, "exp": EXP, "type": "result"}), "version"),
        (msgpack.packb({"v": protocol.PROTOCOL_VERSION, "exp": "other", "type": "result"}),
         "experiment"),
        (msgpack.packb({"v": protocol.PROTOCOL_VERSION, "exp": EXP}), "no type"),
    ],
)
def test_bad_envelopes_are_rejected(payload: bytes, message: str) -> None:
    with pytest.raises(ProtocolError, match=message):
        protocol.unpack(payload, EXP)


def _result_body(**changes) -> dict:
    body = protocol.unpack(protocol.encode_result(EXP, "w1", "1:0", LEASE, small_trajectories(),
                                                  0.1),
                           EXP)
    body.update(changes)
    return body


@pytest.mark.parametrize(
    "field, array, message",
    [
        ("obs", np.full((3, 4, 100), 80, dtype=np.uint8), "obs out of range"),
        ("moves", np.full((3, 4, 100), 5, dtype=np.uint8), "moves out of range"),
        ("targets", np.full((3, 4, 100), 4, dtype=np.uint8), "targets out of range"),
        ("rewards", np.full((3, 100), 5, dtype=np.uint8), "rewards out of range"),
        ("obs", np.zeros((2, 4, 100), dtype=np.uint8), "shape"),
        ("obs", np.zeros((3, 4, 100), dtype=np.int64), "dtype"),
    ],
)
def test_out_of_range_or_misshapen_results_are_rejected(field, array, message) -> None:
    body = _result_body(**{field: protocol.encode_array(array)})
    with pytest.raises(ProtocolError, match=message):
        _decoded(body, 3)


def test_truncated_array_data_is_rejected() -> None:
    body = _result_body()
    body["obs"]["data"] = body["obs"]["data"][:-1]
    with pytest.raises(ProtocolError, match="bytes"):
        _decoded(body, 3)


def test_missing_ids_are_rejected() -> None:
    with pytest.raises(ProtocolError, match="worker_id"):
        _decoded(_result_body(worker_id=""), 3)


def test_batch_with_out_of_range_members_is_rejected() -> None:
    batch = small_batch()
    body = protocol.unpack(protocol.encode_batch(EXP, batch, LEASE), EXP)
    body["move_members"] = protocol.encode_array(np.full((3, 4), 9, dtype=np.int64))
    with pytest.raises(ProtocolError, match="outside"):
        protocol.decode_batch(body)


def test_pickle_is_never_accepted() -> None:
    import pickle

    with pytest.raises(ProtocolError):
        protocol.unpack(pickle.dumps({"v": 1, "exp": EXP, "type": "result"}), EXP)


def test_a_batch_encoded_once_is_handed_out_under_each_lease_token() -> None:
    batch = small_batch()
    wire = protocol.BatchWire(EXP, batch)
    for token in ("0" * 32, "f" * 32, "0123456789abcdef" * 2):
        assert wire.under(token) == protocol.encode_batch(EXP, batch, token)
        assert protocol.decode_assignment_token(protocol.unpack(wire.under(token), EXP)) == token


@pytest.mark.parametrize("lease", [None, 7, "short", "g" * 32, "A" * 32, "a" * 33])
def test_a_result_without_a_proper_lease_token_is_refused(lease) -> None:
    body = protocol.unpack(protocol.encode_result(EXP, "w1", "1:0", LEASE, small_trajectories(),
                                                  0.1), EXP)
    body["lease"] = lease
    with pytest.raises(ProtocolError, match="lease"):
        _decoded(body, 3)
