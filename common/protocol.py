"""The wire protocol between coordinator and workers (docs/design.md §2): msgpack maps, never
pickle.

Every message is a map with ``"v"`` (PROTOCOL_VERSION), ``"exp"`` (the experiment id) and
``"type"``. numpy arrays travel as ``{"dtype", "shape", "data"}`` with a dtype from a short
whitelist. Decoding validates everything (version, ids, types, shapes, dtypes, value ranges)
and raises ProtocolError, so nothing malformed reaches the core.

Messages (worker -> coordinator is a Zenoh ``get`` payload; the reply is the answer):
- ``work_request`` {worker_id, kernel}  ->  ``batch`` {lease, ...} | ``idle`` | ``stop``
  | ``refused`` {reason} (a different kernel version, no liveliness token, or quarantined)
- ``result`` {worker_id, batch_id, lease, obs, moves, targets, rewards, compute_seconds}
  | ``failure`` {worker_id, batch_id, lease, error}  ->  ``ack`` {accepted, reason}

``lease`` is a random token made for each hand-out of a batch; only its holder knows it (a
query's reply goes to the asker alone), so a result or failure without it is not the
holder's. ``kernel`` is the digest of the rollout code (:func:`kernel_version`): a worker
whose code differs would return other trajectories, so it is refused at once.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

import msgpack
import numpy as np

from bfc.common.constants import N_MOVES
from bfc.common.errors import ProtocolError
from bfc.common.parameters import DEFAULT_DOMAIN, DomainParameters
from bfc.common.trajectories import Trajectories

PROTOCOL_VERSION = 3
ASSIGNMENT_TOKEN_LENGTH = 32  #: hex characters of an assignment token (128 random bits)
MAX_EPISODES_PER_BATCH = 1024
MAX_MEMBERS = 1024
_ALLOWED_DTYPES = {"uint8", "int32", "int64", "uint64", "float32", "float64"}
_MAX_ID_LENGTH = 128


def key(experiment: str, *parts: str | None) -> str:
    """The key expression ``bfc/<experiment>/<part>/...`` (a None part is left out): every
    key of the service, this module's and run_protocol.py's, is built here."""
    return "/".join(["bfc", experiment, *(part for part in parts if part is not None)])


def key_coordinator(experiment: str) -> str:
    """Liveliness token of the coordinator serving ``experiment``."""
    return key(experiment, "coordinator")


def key_worker(experiment: str, worker_id: str) -> str:
    """Liveliness token of one worker."""
    return key(experiment, "workers", worker_id)


def key_workers(experiment: str) -> str:
    return key(experiment, "workers", "*")


def key_work(experiment: str, member: str | None = None) -> str:
    """Where workers ask for batches: the first coordinator's key, or a joined process's."""
    return key(experiment, "work", member)


def key_result(experiment: str, member: str | None = None) -> str:
    return key(experiment, "result", member)


def key_status(experiment: str) -> str:
    return key(experiment, "status")


COORDINATOR_DISCOVERY_KEY = "bfc/*/coordinator"


def experiment_from_coordinator_key(key: str) -> str:
    parts = key.split("/")
    if len(parts) != 3 or parts[0] != "bfc" or parts[2] != "coordinator":
        raise ProtocolError(f"not a coordinator token key: {key!r}")
    return parts[1]


# ---------------------------------------------------------------------------------------------
# arrays


def encode_array(array: np.ndarray) -> dict[str, Any]:
    array = np.ascontiguousarray(array)
    if array.dtype.name not in _ALLOWED_DTYPES:
        raise ProtocolError(f"dtype {array.dtype} cannot be sent")
    return {"dtype": array.dtype.name, "shape": list(array.shape), "data": array.tobytes()}


def decode_array(value: Any, name: str, dtype: str, shape: tuple[int | None, ...]) -> np.ndarray:
    """Decode and check one array field; ``None`` in ``shape`` accepts any length there."""
    if not isinstance(value, dict):
        raise ProtocolError(f"field {name!r} is not an array")
    if value.get("dtype") != dtype:
        raise ProtocolError(f"field {name!r} has dtype {value.get('dtype')!r}, expected {dtype}")
    got_shape = value.get("shape")
    if not isinstance(got_shape, list) or len(got_shape) != len(shape):
        raise ProtocolError(f"field {name!r} has shape {got_shape!r}, expected rank {len(shape)}")
    for got, expected in zip(got_shape, shape, strict=True):
        if not isinstance(got, int) or got < 0 or (expected is not None and got != expected):
            raise ProtocolError(f"field {name!r} has shape {got_shape}, expected {list(shape)}")
    data = value.get("data")
    if not isinstance(data, bytes):
        raise ProtocolError(f"field {name!r} has no byte data")
    expected_bytes = int(np.prod(got_shape, dtype=np.int64)) * np.dtype(dtype).itemsize
    if len(data) != expected_bytes:
        raise ProtocolError(f"field {name!r} has {len(data)} bytes, expected {expected_bytes}")
    return np.frombuffer(data, dtype=dtype).reshape(got_shape)


# ---------------------------------------------------------------------------------------------
# envelopes


def pack(experiment: str, message_type: str, **fields: Any) -> bytes:
    body = {"v": PROTOCOL_VERSION, "exp": experiment, "type": message_type}
    body.update(fields)
    return msgpack.packb(body, use_bin_type=True)


def shown(value: Any, limit: int = 60) -> str:
    """A refused value as an error text shows it: its repr, cut to ``limit`` characters (a
    peer's 50 MB field must not become a 200 MB message)."""
    if isinstance(value, (bytes, str, list, dict)) and len(value) > limit:
        return f"{type(value).__name__} of length {len(value)}"
    text = repr(value)
    return text if len(text) <= limit else text[:limit] + "..."


def unpack(payload: bytes, experiment: str | None) -> dict[str, Any]:
    """Parse an envelope, check version and (if given) experiment id. Raises ProtocolError."""
    try:
        body = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as error:  # msgpack raises several unrelated types on garbage
        raise ProtocolError(f"not a msgpack message: {error}") from None
    if not isinstance(body, dict):
        raise ProtocolError("message is not a map")
    if body.get("v") != PROTOCOL_VERSION:
        raise ProtocolError(f"protocol version {shown(body.get('v'))}, expected "
                            f"{PROTOCOL_VERSION}")
    if experiment is not None and body.get("exp") != experiment:
        raise ProtocolError(f"message for experiment {shown(body.get('exp'))}, not "
                            f"{experiment!r}")
    if not isinstance(body.get("type"), str):
        raise ProtocolError("message has no type")
    return body


def unpack_query(payload: bytes | None, experiment: str | None, message_type: str,
                 where: str) -> dict[str, Any]:
    """A query's envelope (:func:`unpack`; any experiment if ``experiment`` is None), which
    must be of ``message_type``: the first step of every ``decode_*_query`` here and in
    run_protocol.py. ``where``: the key's role, as the error names it."""
    if payload is None:
        raise ProtocolError("query has no payload")
    body = unpack(payload, experiment)
    if body["type"] != message_type:
        raise ProtocolError(f"unexpected {shown(body['type'])} on the {where} key")
    return body


def text_field(body: dict[str, Any], name: str) -> str:
    """A non-empty string field of at most 128 characters (an id, a label, a lease)."""
    value = body.get(name)
    if not isinstance(value, str) or not 0 < len(value) <= _MAX_ID_LENGTH:
        raise ProtocolError(f"field {name!r} must be a non-empty string")
    return value


def integer_field(body: dict[str, Any], name: str, low: int, high: int,
                  meaning: str | None = None) -> int:
    """An integer field in [low, high] (never a bool); ``meaning`` words the error."""
    value = body.get(name)
    if not isinstance(value, int) or isinstance(value, bool) or not low <= value <= high:
        raise ProtocolError(f"field {name!r} must be "
                            + (meaning or f"an integer in [{low}, {high}]"))
    return value


def hex_field(body: dict[str, Any], name: str, length: int, meaning: str) -> str:
    """A field of exactly ``length`` lower-case hex characters (a token, a secret)."""
    value = body.get(name)
    if (not isinstance(value, str) or len(value) != length
            or any(c not in "0123456789abcdef" for c in value)):
        raise ProtocolError(f"field {name!r} must be {meaning}")
    return value


# ---------------------------------------------------------------------------------------------
# messages


@dataclass(frozen=True)
class Batch:
    """One rollout task: E episodes of teams drawn from one run's populations, in the run's
    domain (R rovers, O observations, T target types: 4, 80 and 4 by default).

    move_populations float32[R, P, O, 5]; target_populations float32[R, P, O, T];
    move_members, target_members int64[E, R] (indices < P); seeds uint64[E].
    """

    batch_id: str
    sensing: int
    move_populations: np.ndarray
    target_populations: np.ndarray
    move_members: np.ndarray
    target_members: np.ndarray
    seeds: np.ndarray
    domain: DomainParameters = DEFAULT_DOMAIN


def encode_batch(experiment: str, batch: Batch, lease: str) -> bytes:
    """The batch as handed out under ``lease`` (see :class:`BatchWire` to encode it once)."""
    return pack(
        experiment,
        "batch",
        lease=lease,
        batch_id=batch.batch_id,
        sensing=batch.sensing,
        domain=asdict(batch.domain),
        move_populations=encode_array(batch.move_populations),
        target_populations=encode_array(batch.target_populations),
        move_members=encode_array(batch.move_members),
        target_members=encode_array(batch.target_members),
        seeds=encode_array(batch.seeds),
    )


class BatchWire:
    """A batch encoded once, handed out under many leases: the token has a fixed length, so
    each lease's message is the same bytes with the token written in (a 580 KB copy, not a
    new encoding)."""

    _PLACEHOLDER = "0" * ASSIGNMENT_TOKEN_LENGTH

    def __init__(self, experiment: str, batch: Batch) -> None:
        self._template = encode_batch(experiment, batch, self._PLACEHOLDER)
        marker = msgpack.packb("lease") + msgpack.packb(self._PLACEHOLDER)
        self._at = self._template.index(marker) + len(marker) - ASSIGNMENT_TOKEN_LENGTH

    def under(self, lease: str) -> bytes:
        if len(lease) != ASSIGNMENT_TOKEN_LENGTH:
            raise ValueError("a lease token has 32 hex characters")
        at = self._at
        return b"".join((self._template[:at], lease.encode(), self._template[at + len(lease):]))


def decode_assignment_token(body: dict[str, Any]) -> str:
    """The assignment token a batch, result or failure carries (its wire field: ``lease``)."""
    return hex_field(body, "lease", ASSIGNMENT_TOKEN_LENGTH, "a lease token (32 hex characters)")


def decode_domain(body: dict[str, Any]) -> DomainParameters:
    """A batch's domain; a batch without one is of the default domain."""
    value = body.get("domain")
    if value is None:
        return DEFAULT_DOMAIN
    if not isinstance(value, dict):
        raise ProtocolError("field 'domain' is not a map")
    known = {item.name for item in fields(DomainParameters)}
    if set(value) != known:
        raise ProtocolError(f"field 'domain' must have the fields {sorted(known)}")
    try:
        return DomainParameters(**value).validate()
    except (TypeError, ValueError) as error:
        raise ProtocolError(f"field 'domain': {error}") from None


def decode_batch(body: dict[str, Any]) -> Batch:
    domain = decode_domain(body)
    rovers, observations = domain.rovers, domain.observations
    move_populations = decode_array(
        body.get("move_populations"),
        "move_populations",
        "float32",
        (rovers, None, observations, N_MOVES),
    )
    members = move_populations.shape[1]
    if not 0 < members <= MAX_MEMBERS:
        raise ProtocolError(f"batch has {members} members per population")
    target_populations = decode_array(
        body.get("target_populations"),
        "target_populations",
        "float32",
        (rovers, members, observations, domain.target_types),
    )
    seeds = decode_array(body.get("seeds"), "seeds", "uint64", (None,))
    episodes = seeds.shape[0]
    if not 0 < episodes <= MAX_EPISODES_PER_BATCH:
        raise ProtocolError(f"batch has {episodes} episodes")
    move_members = decode_array(
        body.get("move_members"), "move_members", "int64", (episodes, rovers)
    )
    target_members = decode_array(
        body.get("target_members"), "target_members", "int64", (episodes, rovers)
    )
    for name, indices in (("move_members", move_members), ("target_members", target_members)):
        if indices.size and (indices.min() < 0 or indices.max() >= members):
            raise ProtocolError(f"field {name!r} indexes outside the populations")
    for name, tables in (
        ("move_populations", move_populations),
        ("target_populations", target_populations),
    ):
        if not np.all(np.isfinite(tables)) or tables.min() < 0:
            raise ProtocolError(f"field {name!r} holds negative or non-finite probabilities")
    return Batch(
        batch_id=text_field(body, "batch_id"),
        sensing=integer_field(body, "sensing", 0, 1),
        move_populations=move_populations,
        target_populations=target_populations,
        move_members=move_members,
        target_members=target_members,
        seeds=seeds,
        domain=domain,
    )


def encode_result(
    experiment: str,
    worker_id: str,
    batch_id: str,
    lease: str,
    trajectories: Trajectories,
    compute_seconds: float,
) -> bytes:
    return pack(
        experiment,
        "result",
        worker_id=worker_id,
        batch_id=batch_id,
        lease=lease,
        obs=encode_array(trajectories.obs),
        moves=encode_array(trajectories.moves),
        targets=encode_array(trajectories.targets),
        rewards=encode_array(trajectories.rewards),
        compute_seconds=float(compute_seconds),
    )


@dataclass(frozen=True)
class Result:
    """A worker's result as decoded from the wire: ids, token and the four arrays (dtype and
    rank checked). Whether they fit the batch is :meth:`trajectories_for`'s to say, since only
    the coordinator knows the batch."""

    worker_id: str
    batch_id: str
    token: str  #: the assignment token (wire field ``lease``)
    arrays: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]  #: obs, moves, targets, rewards
    compute_seconds: float

    def trajectories_for(self, episodes: int, domain: DomainParameters = DEFAULT_DOMAIN
                         ) -> Trajectories:
        """The trajectories, if they are those of a batch of ``episodes`` episodes in
        ``domain``: shapes and values checked; ProtocolError if not."""
        shape = (episodes, domain.rovers, domain.steps)
        expected = dict(zip(_RESULT_ARRAYS, (shape, shape, shape, (episodes, domain.steps)),
                            strict=True))
        for name, array in zip(_RESULT_ARRAYS, self.arrays, strict=True):
            if array.shape != expected[name]:
                raise ProtocolError(f"field {name!r} has shape {list(array.shape)}, expected "
                                    f"{list(expected[name])}")
        obs, moves, targets, rewards = self.arrays
        try:
            # Writable copies (60 KB a batch): numba compiles a separate specialisation of
            # every critic kernel for read-only buffers, which would stall the coordinator on
            # first use.
            return Trajectories(
                obs=obs.copy(), moves=moves.copy(), targets=targets.copy(),
                rewards=rewards.copy()).validate(steps=domain.steps, domain=domain)
        except ValueError as error:
            raise ProtocolError(str(error)) from None


_RESULT_ARRAYS = ("obs", "moves", "targets", "rewards")
_RESULT_RANKS = (3, 3, 3, 2)


@dataclass(frozen=True)
class Failure:
    worker_id: str
    batch_id: str
    token: str  #: the assignment token (wire field ``lease``)
    error: str


def decode_result_query(payload: bytes | None, experiment: str) -> Result | Failure:
    """A query on a result key, decoded once: a ``result`` or a ``failure``; ProtocolError on
    anything malformed."""
    if payload is None:
        raise ProtocolError("query has no payload")
    body = unpack(payload, experiment)
    if body["type"] == "failure":
        error = body.get("error")
        if not isinstance(error, str):
            raise ProtocolError("field 'error' must be a string")
        return Failure(text_field(body, "worker_id"), text_field(body, "batch_id"),
                       decode_assignment_token(body), error[:2000])
    if body["type"] != "result":
        raise ProtocolError(f"unexpected {shown(body['type'])} on the result key")
    worker_id = text_field(body, "worker_id")
    batch_id = text_field(body, "batch_id")
    token = decode_assignment_token(body)
    arrays = tuple(
        decode_array(body.get(name), name, "uint8", (None,) * rank)
        for name, rank in zip(_RESULT_ARRAYS, _RESULT_RANKS, strict=True))
    compute_seconds = body.get("compute_seconds")
    if not isinstance(compute_seconds, float) or not 0.0 <= compute_seconds < 1e6:
        raise ProtocolError("field 'compute_seconds' must be a non-negative float")
    return Result(worker_id, batch_id, token, arrays, compute_seconds)


def encode_work_request(experiment: str, worker_id: str, kernel: str) -> bytes:
    return pack(experiment, "work_request", worker_id=worker_id, kernel=kernel)


@dataclass(frozen=True)
class WorkRequest:
    worker_id: str
    kernel: str  #: the digest of the worker's rollout code


def decode_work_query(payload: bytes | None, experiment: str) -> WorkRequest:
    """A query on a work key, decoded once; ProtocolError on anything malformed."""
    body = unpack_query(payload, experiment, "work_request", "work")
    return WorkRequest(text_field(body, "worker_id"), text_field(body, "kernel"))


def encode_failure(experiment: str, worker_id: str, batch_id: str, lease: str,
                   error: str) -> bytes:
    return pack(experiment, "failure", worker_id=worker_id, batch_id=batch_id, lease=lease,
                error=error)
