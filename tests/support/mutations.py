"""The fuzzer's messages: mutations of captured real ones, and which of them not to send.

Used by tests/service/test_mutated_messages.py and tests/service/test_message_caps.py, and by
bench/fuzz.py and bench/fuzz_messages.py (which import it from here: tests do not import
bench). tests/support/fuzzing.py captures the messages and sends the mutants.

:class:`Mutator` knows no message's fields: it takes whatever real messages were captured (by
their ``type``), decodes each as msgpack, and mutates the bytes (flips, truncations, garbage,
msgpack headers that promise gigabytes, nesting deeper than msgpack allows) or the decoded
structure at a random place (a value of the wrong type, huge and negative integers, NaN and
infinities, an extra or a missing field, deep nesting, the wrong experiment, version or type,
non-string map keys) or its size (just under and over the key's cap, and a few 50 MB reports).
So it follows the protocol as it changes (a field added to a message is mutated too).

:func:`accepted_on` is the filter: a mutant that the project's own decoders accept on the key
it is sent to is a well-formed message, not a malformed one, and is left out (see fuzzing.py).
For a run lease request or report that means also a captured member's id with that member's
secret (:func:`member_of`): under any other pair the first coordinator refuses it, so it is
sent. (tests/support/member_mutations.py sends the well-formed ones too.)
:func:`legitimate_sizes` measures the largest legitimate messages, which the transport's caps
rest on.
"""

from __future__ import annotations

import math
import random
from typing import Any

import msgpack

from bfc.common import protocol
from bfc.common import run_protocol as rp
from bfc.common.errors import ProtocolError
from bfc.common.zenoh_sessions import MAX_REQUEST_BYTES, MAX_RESULT_BYTES

#: the message types each key accepts (None: any payload, the status key ignores it)
ACCEPTS: dict[str, set[str] | None] = {
    "work": {"work_request"}, "member work": {"work_request"},
    "result": {"result", "failure"}, "member result": {"result", "failure"},
    "run join": {"run_join"}, "run lease": {"run_lease_request"}, "run report": {"run_report"},
    "status": None,
}
#: the type most often mutated for each key (the rest of the time, any captured type)
NATURAL = {"work": "work_request", "member work": "work_request", "result": "result",
           "member result": "result", "run join": "run_join", "run lease": "run_lease_request",
           "run report": "run_report", "status": "status"}
CAPS = {"work": MAX_REQUEST_BYTES, "member work": MAX_REQUEST_BYTES, "status": MAX_REQUEST_BYTES,
        "run lease": MAX_REQUEST_BYTES, "result": MAX_RESULT_BYTES,
        "member result": MAX_RESULT_BYTES}
BIG_REPORT_BYTES = 50 * 2**20


def roles(experiment: str, member: str) -> dict[str, str]:
    """Every key the first coordinator and its joined process serve, by role."""
    return {
        "work": protocol.key_work(experiment), "result": protocol.key_result(experiment),
        "status": protocol.key_status(experiment), "run join": rp.key_run_join(experiment),
        "run lease": rp.key_run_lease(experiment), "run report": rp.key_run_rows(experiment),
        "member work": protocol.key_work(experiment, member),
        "member result": protocol.key_result(experiment, member),
        "wildcard": f"bfc/{experiment}/**",  # reaches every queryable of the experiment
    }


def _paths(node: Any, path: tuple = ()) -> list[tuple]:
    """Every place in a decoded message: map keys and list indices, depth first."""
    found = [path]
    if isinstance(node, dict):
        for key, value in node.items():
            found += _paths(value, (*path, key))
    elif isinstance(node, list):
        for index, value in enumerate(node):
            found += _paths(value, (*path, index))
    return found


def _replace(node: Any, path: tuple, value: Any) -> Any:
    if not path:
        return value
    copy = dict(node) if isinstance(node, dict) else list(node)
    copy[path[0]] = _replace(copy[path[0]], path[1:], value)
    return copy


def _delete(node: Any, path: tuple) -> Any:
    if len(path) == 1:
        copy = dict(node) if isinstance(node, dict) else list(node)
        del copy[path[0]]
        return copy
    copy = dict(node) if isinstance(node, dict) else list(node)
    copy[path[0]] = _delete(copy[path[0]], path[1:])
    return copy


class Mutator:
    """Mutants of the captured messages (type -> payloads), reproducible from ``seed``."""

    def __init__(self, captured: dict[str, list[bytes]], experiment: str, seed: int = 0) -> None:
        self.captured = {kind: payloads for kind, payloads in captured.items() if payloads}
        self.experiment = experiment
        self.rng = random.Random(seed)
        self.episodes = self._episodes()
        #: member id -> secret of every member whose requests were captured: a request under
        #: one of these pairs passes the first coordinator's secret check
        self.credentials = credentials_of(self.captured)
        self.count = 0
        self._byte_mutations = [self.flip, self.truncate, self.append, self.garbage,
                                self.empty, self.promise, self.raw_nesting]
        self._structure_mutations = [self.wrong_type, self.huge_int, self.not_finite,
                                     self.extra_field, self.missing_field, self.deep_nesting,
                                     self.wrong_experiment, self.wrong_version,
                                     self.wrong_message_type, self.non_string_keys]

    def next(self) -> tuple[str, bytes, str]:
        """(role of the key to send it to, payload, name of the mutation)."""
        self.count += 1
        rng = self.rng
        if self.count % 2000 == 0 and "run_report" in self.captured:
            return "run report", self.sized(self._base("run_report"), BIG_REPORT_BYTES), "50 MB"
        role = rng.choice(sorted(NATURAL))
        kind = NATURAL[role] if rng.random() < 0.7 else rng.choice(sorted(self.captured))
        base = self._base(kind if kind in self.captured else rng.choice(sorted(self.captured)))
        if self.count % 97 == 0:
            cap = CAPS.get(role, MAX_RESULT_BYTES)
            over = self.count % 2 == 0
            size = cap + rng.randint(1, 4096) if over else cap - rng.randint(600, 4096)
            wildcard = over and self.count % 3 == 0  # past the filter, to every queryable
            return ("wildcard" if wildcard else role), self.sized(base, size), (
                "over the cap" if over else "near the cap")
        mutations = self._byte_mutations if rng.random() < 0.4 else self._structure_mutations
        mutation = rng.choice(mutations)
        return role, mutation(base), mutation.__name__.replace("_", " ")

    def _base(self, kind: str) -> bytes:
        return self.rng.choice(self.captured[kind])

    def _episodes(self) -> int:
        for payload in self.captured.get("result", []):
            shape = msgpack.unpackb(payload, raw=False).get("obs", {}).get("shape")
            if isinstance(shape, list) and shape:
                return int(shape[0])
        return 1

    # -- bytes -------------------------------------------------------------------------------

    def flip(self, base: bytes) -> bytes:
        data = bytearray(base)
        for _ in range(self.rng.randint(1, 16)):
            if data:
                data[self.rng.randrange(len(data))] ^= 1 << self.rng.randrange(8)
        return bytes(data)

    def truncate(self, base: bytes) -> bytes:
        return base[:self.rng.randrange(max(1, len(base)))]

    def append(self, base: bytes) -> bytes:
        return base + self.rng.randbytes(self.rng.randint(1, 512))

    def garbage(self, base: bytes) -> bytes:
        return self.rng.randbytes(self.rng.randint(1, 4096))

    def empty(self, base: bytes) -> bytes:
        return b""

    def promise(self, base: bytes) -> bytes:
        """A msgpack header that announces gigabytes (map, array, str, bin) and then ends."""
        header = self.rng.choice([b"\xdf", b"\xdd", b"\xdb", b"\xc6"])
        return header + b"\xff\xff\xff\xff" + base[:self.rng.randint(0, 64)]

    def raw_nesting(self, base: bytes) -> bytes:
        return b"\x91" * self.rng.choice([600, 5000, 60_000]) + b"\xc0"

    # -- structure ---------------------------------------------------------------------------

    def _mutate_at(self, base: bytes, value_of) -> bytes:
        body = msgpack.unpackb(base, raw=False, strict_map_key=False)
        path = self.rng.choice(_paths(body)[1:] or [()])
        return msgpack.packb(_replace(body, path, value_of()), use_bin_type=True)

    def _any_value(self) -> Any:
        rng = self.rng
        return rng.choice([None, True, -1, 0, 2**64 - 1, 1.5, math.nan, "", "x" * 200,
                           b"\x00" * rng.randint(0, 64), [], [1, "a"], {}, {"dtype": "uint8"},
                           {"dtype": "float64", "shape": [2**40], "data": b""}])

    def wrong_type(self, base: bytes) -> bytes:
        return self._mutate_at(base, self._any_value)

    def huge_int(self, base: bytes) -> bytes:
        return self._mutate_at(base, lambda: self.rng.choice(
            [2**63 - 1, -2**63, 2**64 - 1, -1, -2**31, 10**18, 2**31]))

    def not_finite(self, base: bytes) -> bytes:
        return self._mutate_at(base, lambda: self.rng.choice([math.nan, math.inf, -math.inf]))

    def deep_nesting(self, base: bytes) -> bytes:
        def nested() -> Any:
            value: Any = 0
            for _ in range(self.rng.randint(50, 400)):
                value = [value]
            return value
        return self._mutate_at(base, nested)

    def extra_field(self, base: bytes) -> bytes:
        body = msgpack.unpackb(base, raw=False, strict_map_key=False)
        maps = [path for path in _paths(body) if isinstance(_at(body, path), dict)]
        path = self.rng.choice(maps)
        target = dict(_at(body, path))
        for _ in range(self.rng.randint(1, 50)):
            target[self.rng.randbytes(6).hex()] = self._any_value()
        return msgpack.packb(_replace(body, path, target), use_bin_type=True)

    def missing_field(self, base: bytes) -> bytes:
        body = msgpack.unpackb(base, raw=False, strict_map_key=False)
        inner = [path for path in _paths(body) if path and isinstance(_at(body, path[:-1]),
                                                                     dict)]
        return msgpack.packb(_delete(body, self.rng.choice(inner)), use_bin_type=True)

    def _envelope(self, base: bytes, name: str, value: Any) -> bytes:
        body = msgpack.unpackb(base, raw=False, strict_map_key=False)
        body[name] = value
        return msgpack.packb(body, use_bin_type=True)

    def wrong_experiment(self, base: bytes) -> bytes:
        return self._envelope(base, "exp", self.rng.choice(
            ["", "e" + self.rng.randbytes(5).hex(), self.experiment + "x", None, 7]))

    def wrong_version(self, base: bytes) -> bytes:
        return self._envelope(base, "v", self.rng.choice(
            [0, 2, -1, 2**64 - 1, "1", 1.0, None]))

    def wrong_message_type(self, base: bytes) -> bytes:
        return self._envelope(base, "type", self.rng.choice(
            [*sorted(self.captured), "batch", "ack", "stop", "", None, 5, ["result"]]))

    def non_string_keys(self, base: bytes) -> bytes:
        body = msgpack.unpackb(base, raw=False, strict_map_key=False)
        body[self.rng.choice([1, -1, 2.5, b"k", None])] = "x"
        return msgpack.packb(body, use_bin_type=True)

    def sized(self, base: bytes, size: int) -> bytes:
        """The message with a random field replaced by bytes so that it is ``size`` long."""
        body = msgpack.unpackb(base, raw=False, strict_map_key=False)
        path = self.rng.choice(_paths(body)[1:])
        payload = msgpack.packb(_replace(body, path, b""), use_bin_type=True)
        filler = max(0, size - len(payload) - 5)  # a bin32 header
        return msgpack.packb(_replace(body, path, b"\x00" * filler), use_bin_type=True)


def credentials_of(captured: dict[str, list[bytes]]) -> dict[str, str]:
    """member id -> secret, from the captured run lease requests and run reports."""
    found = {}
    for kind in ("run_lease_request", "run_report"):
        for payload in captured.get(kind, ()):
            body = msgpack.unpackb(payload, raw=False, strict_map_key=False)
            if isinstance(body.get("member_id"), str) and isinstance(body.get("secret"), str):
                found[body["member_id"]] = body["secret"]
    return found


def member_of(body: dict, credentials: dict[str, str]) -> str:
    """The member id of a lease request or report if the first coordinator would take it as
    that member's (a well-formed id and secret, and the secret is the member's); else
    ProtocolError, as run_lending.py says."""
    member_id = protocol.text_field(body, "member_id")
    if credentials.get(member_id) != rp.decode_secret(body):
        raise ProtocolError(f"{member_id[:64]!r} is not a member, or its secret is wrong")
    return member_id


def valid_count(body: dict) -> bool:
    """Whether run_lending.py takes the lease request's count (never True or False)."""
    count = body.get("count")
    return (isinstance(count, int) and not isinstance(count, bool)
            and 0 <= count <= rp.MAX_RUNS_PER_MESSAGE)


def _at(node: Any, path: tuple) -> Any:
    for step in path:
        node = node[step]
    return node


def accepted_on(role: str, payload: bytes, mutator: Mutator) -> bool:
    """Whether the coordinator's decoders take ``payload`` as a well-formed message on the
    key of ``role`` (the wildcard reaches them all)."""
    if role == "wildcard":
        return any(accepted_on(each, payload, mutator) for each in ACCEPTS)
    accepts = ACCEPTS[role]
    try:
        body = protocol.unpack(payload, mutator.experiment)
        if accepts is None or body["type"] not in accepts:
            return False
        experiment = mutator.experiment
        match body["type"]:
            case "work_request":
                protocol.decode_work_query(payload, experiment)
            case "run_join":
                rp.decode_join_query(payload, experiment)
            case "run_lease_request":
                member_of(body, mutator.credentials)
                if not valid_count(body):
                    return False
            case "run_report":
                member_of(body, mutator.credentials)
                rp.decode_run_rows_query(payload, experiment)
            case "result":
                result = protocol.decode_result_query(payload, experiment)
                result.trajectories_for(mutator.episodes)
            case "failure":
                protocol.decode_result_query(payload, experiment)
    except ProtocolError:
        return False
    except Exception:  # a decoder that raises anything else is a bug the fuzz should show
        return False
    return True


def legitimate_sizes(generations: int = 20) -> dict[str, int]:
    """The largest legitimate messages, in bytes (common/zenoh_sessions.py's caps rest on them),
    with every variant's checkpoint ``generations`` in (its size does not change after)."""
    import numpy as np

    from bfc.common.constants import N_ROVERS, N_STEPS
    from bfc.common.domain import rollout
    from bfc.common.trajectories import Trajectories
    from bfc.coordinator import run_checkpoints as checkpoint
    from bfc.coordinator.critics import variant_names
    from bfc.coordinator.run import Run
    from bfc.coordinator.run_records import RunConfig

    experiment, worker = "e0123456789", "h" * 40 + "-123456-abcdef"
    sizes: dict[str, int] = {}
    biggest = b""
    for variant in variant_names():
        run = Run(1, RunConfig(variant, seed=0, sensing=0, generations=generations + 5))
        for _ in range(generations):
            batch = run.next_batch()
            trajectories = rollout(batch.move_populations, batch.target_populations,
                                   batch.move_members, batch.target_members, batch.seeds,
                                   batch.sensing)
            run.apply(trajectories)
        state = checkpoint.dump(run)
        biggest = max(biggest, state, key=len)
        sizes[f"checkpoint {variant}"] = len(state)
        sizes[f"lease of one run {variant}"] = len(rp.encode_lease(
            experiment, [rp.LeasedRun(1, "t" * 32, "{" + "x" * 400 + "}", state)], False))
    row = [1, 1.0, None, 1.0, 1.0, 1.0, 1.0, None, None, 0.01]
    sizes["report of one run: 600 rows and the biggest checkpoint"] = len(rp.encode_run_rows(
        experiment, worker, 1.0, [rp.RunRows(1, "t" * 32, rows=[row] * 600,
                                               checkpoint=[600, biggest])], []))
    lease = "0" * protocol.ASSIGNMENT_TOKEN_LENGTH
    sizes["batch, real"] = len(protocol.encode_batch(experiment, batch, lease))
    sizes["result, real"] = len(protocol.encode_result(experiment, worker, batch.batch_id,
                                                       lease, trajectories, 1.0))
    episodes, members = protocol.MAX_EPISODES_PER_BATCH, protocol.MAX_MEMBERS
    zeros = np.zeros((episodes, N_ROVERS, N_STEPS), np.uint8)
    sizes["result, MAX_EPISODES_PER_BATCH"] = len(protocol.encode_result(
        experiment, worker, "123:5999", lease, Trajectories(zeros, zeros, zeros, zeros[:, 0]),
        1.0))
    sizes["batch, the protocol's largest"] = len(protocol.encode_batch(experiment, protocol.Batch(
        "123:5999", 0, np.zeros((4, members, 80, 5), np.float32),
        np.zeros((4, members, 80, 4), np.float32), np.zeros((episodes, 4), np.int64),
        np.zeros((episodes, 4), np.int64), np.zeros(episodes, np.uint64)), lease))
    sizes["work request"] = len(protocol.encode_work_request(experiment, worker, "k" * 16))
    sizes["run lease request"] = len(rp.encode_lease_request(experiment, worker, "f" * 32,
                                                             rp.MAX_RUNS_PER_MESSAGE))
    sizes["run join"] = len(rp.encode_join(experiment, "h" * 64))
    return sizes
