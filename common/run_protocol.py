"""The protocol between an experiment's first coordinator and the coordinators that join it.

The first coordinator (``bfc-coordinator start``) owns the results database and the queue of
runs. A joined coordinator (``bfc-coordinator join``) leases runs, computes them, and streams
what they produce back; only the first one writes SQLite (docs/design.md §6). Messages are
envelopes of common/protocol.py (version and experiment checked), each a Zenoh ``get`` whose
reply answers:

- ``run_join`` {label}  ->  ``run_joined`` {member_id, secret}: the first coordinator names the
  new member (its label, a readable host-pid text, plus random characters) and gives it a
  random 128-bit ``secret``, which every later request of the member carries. The id is
  public (the member's liveliness token shows it), the secret never leaves the two processes.
- ``run_lease_request`` {member_id, secret, count}  ->  ``run_lease`` {runs, finished}: up to
  ``count`` runs, each {run_id, lease, config, state}: ``lease`` a random token naming this lease,
  ``config`` the stored RunConfig (its JSON text, as stored), ``state`` the latest
  checkpoint's bytes or None (start at generation 0). ``finished``: every run of the
  experiment is finished; the member may exit.
- ``run_report`` {member_id, secret, rate, runs, events}  ->  ``run_report_ack`` {refused,
  quarantined}: for each leased run, {run_id, lease, rows, generations_done, status,
  evaluation, checkpoint}; the runs whose lease the member no longer holds are ``refused`` and
  must be dropped. ``quarantined`` (a text, or absent): the first coordinator found this
  member's work wrong and refuses it from now on; the member stops.

A member holds its leases only while its liveliness token ``bfc/<exp>/members/<id>`` lives,
and only while it makes progress (coordinator/service/member_trust.py). What a report may say
is checked by coordinator/service/run_rows_checks.py.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from bfc.common.errors import ProtocolError
from bfc.common.protocol import (
    hex_field,
    integer_field,
    key,
    pack,
    shown,
    text_field,
    unpack_query,
)

#: Fields of a generation row on the wire, in order (GenerationRecord's fields).
ROW_FIELDS = (
    "generation", "score", "trace_lambda", "mean_fitness", "best_fitness", "mean_return",
    "best_return", "critic_f", "critic_error", "train_seconds",
)
STATUSES = ("running", "completed", "failed", "released")
MAX_RUNS_PER_MESSAGE = 4096
MAX_ROWS_PER_RUN = 1_000_000
MAX_EVENTS_PER_RUN_ROWS = 256  #: a run rows message with more is refused as malformed
SECRET_LENGTH = 32  #: hex characters of a member's secret (128 random bits)


def key_members(experiment: str) -> str:
    return key(experiment, "members", "*")


def key_member(experiment: str, member_id: str) -> str:
    return key(experiment, "members", member_id)


def key_run_lease(experiment: str) -> str:
    return key(experiment, "runs", "lease")


def key_run_rows(experiment: str) -> str:
    """Where a member sends its run rows (the wire key keeps its first name, ``report``)."""
    return key(experiment, "runs", "report")


def key_run_join(experiment: str) -> str:
    return key(experiment, "runs", "join")


def encode_join(experiment: str, label: str) -> bytes:
    return pack(experiment, "run_join", label=label[:64])


def decode_join_query(payload: bytes | None, experiment: str) -> str:
    """The label a joining member asks to be named by (letters, digits, '-', '_', '.'), from a
    query on the join key; ProtocolError on anything malformed."""
    label = text_field(unpack_query(payload, experiment, "run_join", "join"), "label")
    if len(label) > 64 or not all(c.isascii() and (c.isalnum() or c in "-_.") for c in label):
        raise ProtocolError("field 'label' must be up to 64 letters, digits, '-', '_' or '.'")
    return label


def encode_joined(experiment: str, member_id: str, secret: str) -> bytes:
    return pack(experiment, "run_joined", member_id=member_id, secret=secret)


def decode_joined(body: dict[str, Any]) -> tuple[str, str]:
    if body.get("type") != "run_joined":
        raise ProtocolError(f"expected run_joined, got {shown(body.get('type'))}")
    return text_field(body, "member_id"), decode_secret(body)


def decode_secret(body: dict[str, Any]) -> str:
    return hex_field(body, "secret", SECRET_LENGTH, f"{SECRET_LENGTH} hex characters")


def encode_lease_request(experiment: str, member_id: str, secret: str, count: int) -> bytes:
    return pack(experiment, "run_lease_request", member_id=member_id, secret=secret,
                count=count)


@dataclass(frozen=True)
class LeaseRequest:
    """A member asking for up to ``count`` runs."""

    member_id: str
    secret: str
    count: int


def decode_lease_query(payload: bytes | None, experiment: str) -> LeaseRequest:
    """A query on the run lease key, decoded once; ProtocolError on anything malformed."""
    body = unpack_query(payload, experiment, "run_lease_request", "lease")
    return LeaseRequest(text_field(body, "member_id"), decode_secret(body),
                        integer_field(body, "count", 0, MAX_RUNS_PER_MESSAGE,
                                      "a small non-negative integer"))


@dataclass(frozen=True)
class LeasedRun:
    run_id: int
    lease: str
    config: str  #: the stored config JSON (store/run_config.py)
    state: bytes | None


@dataclass
class RunRows:
    """What a member says of one leased run since its last run rows message."""

    run_id: int
    lease: str
    status: str = "running"
    generations_done: int = 0
    rows: list[list[Any]] = field(default_factory=list)
    evaluation: list[Any] | None = None  #: [episodes, mean_return, sd_return]
    checkpoint: list[Any] | None = None  #: [step, state bytes]
    final_state: list[Any] | None = None  #: [step, final distributions bytes] (completed)
    #: [[generation, seed text, move policies bytes, target policies bytes]] for replays
    logging_teams: list[Any] = field(default_factory=list)
    #: delete the stored rows from this generation on before writing ``rows`` (or None)
    rewind: int | None = None


def encode_lease(experiment: str, runs: list[LeasedRun], finished: bool) -> bytes:
    return pack(experiment, "run_lease", finished=finished, runs=[
        {"run_id": run.run_id, "lease": run.lease, "config": run.config, "state": run.state}
        for run in runs
    ])


def decode_lease(body: dict[str, Any]) -> tuple[list[LeasedRun], bool]:
    if body.get("type") != "run_lease":
        raise ProtocolError(f"expected run_lease, got {body.get('type')!r}")
    runs = _list(body, "runs")
    leased = []
    for item in runs:
        if not isinstance(item, dict):
            raise ProtocolError("a leased run is not a map")
        state = item.get("state")
        if state is not None and not isinstance(state, bytes):
            raise ProtocolError("a leased run's state is not bytes")
        config = item.get("config")
        if not isinstance(config, str) or len(config) > 65536:
            raise ProtocolError("a leased run's config is not a JSON text")
        leased.append(LeasedRun(_int(item, "run_id"), text_field(item, "lease"), config, state))
    return leased, bool(body.get("finished"))


def encode_run_rows(experiment: str, member_id: str, rate: float, runs: list[RunRows],
                  events: list[list[Any]], secret: str = "0" * SECRET_LENGTH) -> bytes:
    return pack(experiment, "run_report", member_id=member_id, secret=secret,
                rate=float(rate), events=events,
                runs=[{"run_id": r.run_id, "lease": r.lease, "status": r.status,
                       "generations_done": r.generations_done, "rows": r.rows,
                       "evaluation": r.evaluation, "checkpoint": r.checkpoint,
                       "final_state": r.final_state, "logging_teams": r.logging_teams,
                       "rewind": r.rewind}
                      for r in runs])


@dataclass(frozen=True)
class RunRowsMessage:
    """A member's run rows message: who sends it, its rate in generations/s, the rows of each
    run it holds, and its own events ([kind, detail, worker_id, run_id])."""

    member_id: str
    secret: str
    rate: float
    runs: list[RunRows]
    events: list[list[Any]]


def decode_run_rows_query(payload: bytes | None, experiment: str | None) -> RunRowsMessage:
    """A query on the run rows key, decoded once; ProtocolError on anything malformed. Shapes
    and types are checked here; whether the values fit the lease they claim is
    coordinator/service/run_rows_checks.py's to say."""
    body = unpack_query(payload, experiment, "run_report", "report")
    member = text_field(body, "member_id")
    secret = decode_secret(body)
    rate = body.get("rate")
    if not isinstance(rate, float) or not 0.0 <= rate < 1e9:
        raise ProtocolError("field 'rate' must be a non-negative float")
    reports = []
    for item in _list(body, "runs"):
        if not isinstance(item, dict):
            raise ProtocolError("a run's rows are not a map")
        status = item.get("status")
        if status not in STATUSES:
            raise ProtocolError(f"unknown run status {shown(status)}")
        rows = item.get("rows")
        if not isinstance(rows, list) or len(rows) > MAX_ROWS_PER_RUN:
            raise ProtocolError("field 'rows' must be a list")
        for row in rows:
            _check_row(row)
        evaluation = item.get("evaluation")
        if evaluation is not None and not (
                isinstance(evaluation, list) and len(evaluation) == 3
                and isinstance(evaluation[0], int)
                and all(isinstance(v, float) for v in evaluation[1:])):
            raise ProtocolError("field 'evaluation' must be [episodes, mean, sd]")
        checkpoint = item.get("checkpoint")
        if checkpoint is not None and not (
                isinstance(checkpoint, list) and len(checkpoint) == 2
                and isinstance(checkpoint[0], int) and isinstance(checkpoint[1], bytes)):
            raise ProtocolError("field 'checkpoint' must be [step, bytes]")
        final_state = item.get("final_state")
        if final_state is not None and not (
                isinstance(final_state, list) and len(final_state) == 2
                and isinstance(final_state[0], int) and isinstance(final_state[1], bytes)):
            raise ProtocolError("field 'final_state' must be [step, bytes]")
        teams = item.get("logging_teams", [])
        if not isinstance(teams, list) or not all(
                isinstance(team, list) and len(team) == 4 and isinstance(team[0], int)
                and isinstance(team[1], str) and len(team[1]) <= 20 and team[1].isdigit()
                and isinstance(team[2], bytes) and isinstance(team[3], bytes)
                for team in teams):
            raise ProtocolError("field 'logging_teams' must be [[generation, seed, bytes, "
                                "bytes]]")
        rewind = item.get("rewind")
        if rewind is not None:
            rewind = _int(item, "rewind")
        reports.append(RunRows(_int(item, "run_id"), text_field(item, "lease"), status,
                                 _int(item, "generations_done"), rows, evaluation, checkpoint,
                                 final_state, teams, rewind))
    events = _list(body, "events")
    if len(events) > MAX_EVENTS_PER_RUN_ROWS:
        raise ProtocolError(
            f"a run rows message may carry at most {MAX_EVENTS_PER_RUN_ROWS} events")
    for event in events:
        if not (isinstance(event, list) and len(event) == 4 and isinstance(event[0], str)):
            raise ProtocolError("an event must be [kind, detail, worker_id, run_id]")
    return RunRowsMessage(member, secret, rate, reports, events)


def _check_row(row: Any) -> None:
    if not isinstance(row, list) or len(row) != len(ROW_FIELDS):
        raise ProtocolError(f"a row must be a list of {len(ROW_FIELDS)} values")
    if not isinstance(row[0], int) or isinstance(row[0], bool) or row[0] < 0:
        raise ProtocolError("a row's generation must be a non-negative integer")
    for value, name in zip(row[1:], ROW_FIELDS[1:], strict=True):
        nullable = name in ("trace_lambda", "critic_f", "critic_error")
        if not (isinstance(value, float) or (nullable and value is None)):
            raise ProtocolError(f"a row's {name} must be a float")


def _list(body: dict[str, Any], name: str) -> list[Any]:
    value = body.get(name)
    if not isinstance(value, list) or len(value) > MAX_RUNS_PER_MESSAGE * 16:
        raise ProtocolError(f"field {name!r} must be a list")
    return value


def _int(body: dict[str, Any], name: str) -> int:
    return integer_field(body, name, 0, 2**62 - 1, "a non-negative integer")


def row_of(record: Any) -> list[Any]:
    """A GenerationRecord as a wire row (:data:`ROW_FIELDS`, in order)."""
    return [getattr(record, name) for name in ROW_FIELDS]
