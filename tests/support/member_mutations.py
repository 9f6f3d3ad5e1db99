"""Messages for the member keys: joins, run lease requests and run reports, most of them
well-formed and lying (tests/support/member_fuzzing.py sends them).

mutations.py leaves out what the first coordinator's decoders accept; this module is about
those messages: requests that carry a real member's id *and secret*, so that they pass the
secret check and reach the checks of what a member may say (run_rows_checks.py,
leased_run_rows.py, the events' bounds in run_lending.py). :class:`MemberMutator` speaks as

- ``honest``: the joined process the spy listened to (its id and secret, taken from its
  captured lease requests and reports), with its captured reports mutated and replayed. The
  first of these that reaches the report checks quarantines it, which is the right outcome:
  its work is undone and computed again. Until ``honest_after`` of the messages are sent,
  only mutants that the first coordinator refuses before the checks (or takes without harm:
  events, reports of no run) carry its credentials, so that it works for a while first; then
  they may reach the checks (and lease runs it never asked for, a theft the lease expiry
  undoes), mutants of the latest reports the harness heard it send
  (:meth:`MemberMutator.refresh`: the first ones name leases it no longer holds).
- ``fake``: members this harness joins itself (``run_join`` with a valid label). One at a
  time leases a run with a real lease request and reports on it: rows of real values
  renumbered from the generation its lease expects, then mutated (NaN, infinities, huge and
  fractional values, gaps, repeats, rows past the run's end, wrong statuses, damaged
  checkpoints, checkpoints of other runs or steps, early evaluations and final states,
  rewinds out of its span, logging teams in and out of it, full and foreign event lists,
  stale and wrong tokens, runs it does not hold) or not (a *plausible* lie: real values at
  the wrong generation, which only span verification can tell). A fake that is quarantined
  is replaced by a new join, up to ``max_fakes`` alive at once; after a fake's lease ends,
  the fakes wait :data:`FAKE_PAUSE` messages before they ask for a run again, so that the
  honest processes get theirs. Also *spammers*: members joined only to send one report of a
  full list of events about no run, each a new member with its own share of events.
- ``forged``: ids and secrets that are not a member's (unknown ids, wrong or malformed
  secrets, one member's id with another's secret, the first coordinator's own name
  ``owner``) and members already quarantined.
- ``none``: joins (malformed labels, and the valid ones that make the fakes), and mutants of
  mutations.py's :class:`~tests.support.mutations.Mutator` on the three keys, for breadth.

Every message comes as a :class:`Message`; :meth:`MemberMutator.answered` reads its reply
(a fake's id and secret, its leases, whether a report was refused or quarantined it, and where
a taken report left its lease, as run_rows_checks.py computes it), so the fakes follow what the
first coordinator made of them. Reproducible from ``seed`` up to the replies' timing.
"""

from __future__ import annotations

import math
import random
import threading
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import msgpack

from bfc.common import protocol
from bfc.common import run_protocol as rp
from bfc.common.errors import ProtocolError
from bfc.coordinator.run_records import RunConfig
from bfc.coordinator.service.run_rows_checks import (
    LeaseView,
    RunRowsRefused,
    check_run_rows,
    score_bound,
)
from bfc.coordinator.store.run_config import config_from_json
from tests.support.mutations import Mutator, accepted_on, credentials_of, valid_count

ROLES = ("run join", "run lease", "run report")
#: messages after a fake's lease ended before a fake asks for a run again: the run it held
#: goes back to the front of the queue, and the honest processes must get their turn at it
FAKE_PAUSE = 60


@dataclass(frozen=True)
class Credentials:
    member_id: str
    secret: str


@dataclass
class Lease:
    """A run a fake member holds, and where the first coordinator expects it to go on."""

    run_id: int
    token: str
    config: RunConfig | None  #: None: a captured lease of the honest member
    state: bytes | None  #: the checkpoint it was leased with
    start_step: int
    start: int  #: the generation its lease started at
    next: int  #: the generation of the next row the first coordinator expects

    @property
    def generations(self) -> int:
        return 10**6 if self.config is None else self.config.generations

    @property
    def bound(self) -> float:
        return 1e6 if self.config is None else score_bound(self.config)


@dataclass
class Fake:
    """A member this harness joined: real id and secret, real leases, lying reports."""

    credentials: Credentials
    leases: dict[int, Lease] = field(default_factory=dict)
    asking: bool = False  #: a lease request of it is in flight
    asked: int = 0  #: lease requests answered with no run
    quarantined: bool = False
    old_tokens: list[str] = field(default_factory=list)


@dataclass
class Message:
    role: str
    payload: bytes
    mutation: str
    who: str  #: honest, fake, forged or none
    fake: Fake | None = None
    lease: Lease | None = None
    join: bool = False  #: a valid join: its reply names a new fake
    spammer: bool = False  #: a valid join whose member only adds events
    lease_request: bool = False  #: a valid lease request of ``fake``


@dataclass
class Tally:
    """What the fakes and the honest member went through (the figures' member part)."""

    fakes_joined: int = 0
    spammers_joined: int = 0  #: members joined only to add a report's worth of events
    fakes_quarantined: int = 0
    runs_leased_to_fakes: int = 0
    fake_reports_taken: int = 0  #: fake reports neither refused nor quarantining
    fake_rows_taken: int = 0  #: rows of those (lies the checks could not tell)
    honest_quarantined_at: int | None = None  #: messages sent when the honest member was
    honest_quarantine: str | None = None  #: the reason, as the reply says it
    quarantine_reasons: dict[str, int] = field(default_factory=dict)  #: by first words
    #: what became of the honest member's reports once they may reach the checks
    honest_replies: dict[str, int] = field(default_factory=dict)


def _body(payload: bytes) -> dict:
    return msgpack.unpackb(payload, raw=False, strict_map_key=False)


def _pack(body: dict) -> bytes:
    return msgpack.packb(body, use_bin_type=True)


def step_of(blob: bytes | None) -> int:
    return 0 if blob is None else int(_body(blob)["step"])


class MemberMutator:
    def __init__(self, captured: dict[str, list[bytes]], experiment: str, seed: int = 0,
                 messages: int = 10_000, honest_after: float = 0.3, max_fakes: int = 3,
                 runs: int = 1, max_fake_runs: int = 1) -> None:
        self.experiment = experiment
        self.rng = random.Random(seed)
        self.messages = messages
        self.honest_after = int(messages * honest_after)
        self.max_fakes = max_fakes
        #: runs all fakes hold at once at most, so that the honest processes have runs too
        self.max_fake_runs = max_fake_runs
        self.runs = runs  #: run ids are 1..runs
        credentials = credentials_of(captured)
        if len(credentials) != 1:
            raise ValueError(f"expected one joined process's credentials, got {credentials}")
        (member_id, secret), = credentials.items()
        self.honest = Credentials(member_id, secret)
        self.joins = [_body(p) for p in captured.get("run_join", ())] or [
            _body(rp.encode_join(experiment, "fuzz-host-1"))]
        self.lease_requests = [_body(p) for p in captured["run_lease_request"]]
        self.reports = [_body(p) for p in captured["run_report"]]
        self.with_rows = [body for body in self.reports
                          if any(run.get("rows") for run in body.get("runs", ()))]
        if not self.with_rows:
            raise ValueError("no captured run report carries rows")
        self.rows = [row for body in self.with_rows for run in body["runs"] for row in
                     run["rows"]]
        self.checkpoints = [tuple(run["checkpoint"]) for body in self.reports
                            for run in body.get("runs", ()) if run.get("checkpoint")]
        self.generic = Mutator(captured, experiment, seed + 1)
        self.sent = 0
        self.honest_quarantined = False
        self.fakes: list[Fake] = []
        self.retired: list[Fake] = []  #: quarantined fakes
        self.spammers: list[Credentials] = []  #: joined, to add events and nothing else
        self.joining = 0  #: valid joins in flight
        self.failed_sent = False
        self._fakes_wait_until = 0
        self.tally = Tally()
        self.by_mutation: Counter[str] = Counter()
        self._lock = threading.Lock()

    def refresh(self, reports: list[bytes]) -> int:
        """More of the honest member's reports, heard while it is fuzzed: its mutants take
        the latest (those captured first name leases it no longer holds once their runs are
        done); how many of them carry rows."""
        fresh = [_body(payload) for payload in reports]
        fresh = [body for body in fresh if body.get("member_id") == self.honest.member_id
                 and body.get("secret") == self.honest.secret]
        with_rows = [body for body in fresh
                     if any(run.get("rows") for run in body.get("runs", ()))]
        with self._lock:
            self.with_rows = (self.with_rows + with_rows)[-4:]
            self.reports = (self.reports + fresh)[-8:]
        return len(with_rows)

    # -- what to send next -------------------------------------------------------------------

    def next(self) -> Message:
        with self._lock:
            self.sent += 1
            message = self._next()
        self.by_mutation[message.mutation] += 1
        return message

    def _next(self) -> Message:
        rng = self.rng
        if len(self.fakes) + self.joining < self.max_fakes:
            self.joining += 1
            return self._valid_join()
        for fake in self.fakes:
            if self._fake_runs() < self.max_fake_runs and not fake.leases and not (
                    fake.asking) and rng.random() < 0.3 / (1 + fake.asked):
                fake.asking = True
                return self._lease(fake.credentials, 1, "lease for a fake", "fake", fake,
                                   valid=True)
        if self.spammers:  # a new member's first and only report: its full share of events
            who = self.spammers.pop()
            body = self._envelope(who, [], [["fuzz", "s" * 500, None, None]] *
                                  rp.MAX_EVENTS_PER_RUN_ROWS)
            return Message("run report", _pack(body), "events of a new member", "fake")
        roll = rng.random()
        if roll < 0.02:
            message = self._valid_join("join of a spammer")
            message.join, message.spammer = False, True
            return message
        if roll < 0.07:
            return self._bad_join()
        if roll < 0.10:
            role, payload, mutation = self.generic.next()
            role = rng.choice(ROLES)
            while not self._honest_deep() and accepted_on(role, payload, self.generic):
                role, payload, mutation = self.generic.next()  # under the honest name
                role = rng.choice(ROLES)
            return Message(role, payload, f"generic {mutation}", "none")
        if roll < 0.25:
            return self._lease_mutant()
        return self._report_mutant()

    # -- joins -------------------------------------------------------------------------------

    def _valid_join(self, name: str = "join of a fake") -> Message:
        body = dict(self.rng.choice(self.joins))
        body["label"] = f"fuzz-{self.rng.randbytes(3).hex()}"
        return Message("run join", _pack(body), name, "none", join=True)

    def _bad_join(self) -> Message:
        rng = self.rng
        body = dict(rng.choice(self.joins))
        label = rng.choice(["", "x" * 65, "a/b", "*", "**", "$*", "é", "a b", "a\x00b", None,
                            7, 1.5, [], {"label": "x"}, b"bytes", "../../x", "owner/x"])
        name = rng.choice(["label wrong", "label missing", "type wrong", "extra fields"])
        if name == "label wrong":
            body["label"] = label
        elif name == "label missing":
            body.pop("label", None)
        elif name == "type wrong":
            body["type"] = rng.choice(["run_joined", "run_lease_request", "run_report", ""])
        else:
            for _ in range(rng.randint(1, 40)):
                body[rng.randbytes(4).hex()] = rng.randbytes(rng.randint(0, 64))
            body["label"] = label if isinstance(label, str) and label else "x" * 65
        return Message("run join", _pack(body), f"join: {name}", "none")

    # -- lease requests ----------------------------------------------------------------------

    def _fake_runs(self) -> int:
        """Runs the fakes hold or ask for; at the cap while a freed run waits for the honest
        processes (FAKE_PAUSE messages after a fake's lease ended)."""
        if self.sent < self._fakes_wait_until:
            return self.max_fake_runs
        return sum(len(fake.leases) + fake.asking for fake in self.fakes)

    def _lease(self, who: Credentials, count: Any, mutation: str, kind: str,
               fake: Fake | None = None, valid: bool = False) -> Message:
        body = dict(self.rng.choice(self.lease_requests))
        body.update(member_id=who.member_id, secret=who.secret, count=count)
        return Message("run lease", _pack(body), mutation, kind, fake=fake,
                       lease_request=valid)

    def _lease_mutant(self) -> Message:
        rng = self.rng
        deep = self._honest_deep()
        who, kind = self._speaker(allow_honest=True)
        count = rng.choice([0, 1, 2, 64, 4096, 4097, -1, 2**63, "1", 1.5, None, True, [1]])
        leases = valid_count({"count": count}) and count > 0
        fake = next((f for f in self.fakes if f.credentials == who), None)
        if leases and (kind == "honest" and not deep or fake is not None and (
                fake.asking or self._fake_runs() >= self.max_fake_runs)):
            count = rng.choice([-1, 4097, "1"])  # no more runs for them now
        elif leases and kind == "honest":
            count = min(count, 2)  # runs it never asked for, stolen under its name
        name = f"lease: count {count!r}"[:40]
        if fake is not None and valid_count({"count": count}) and count > 0:
            fake.asking = True  # its answer leases runs to it: follow them
            return self._lease(who, count, name, kind, fake, valid=True)
        message = self._lease(who, count, name, kind)
        if rng.random() < 0.2:  # the envelope or the fields themselves
            body = _body(message.payload)
            field_name = rng.choice(["member_id", "secret", "count", "type", "v", "exp"])
            body[field_name] = rng.choice([None, "", -5, "x" * 200, [], {}, b"\x00"])
            message = Message("run lease", _pack(body), f"lease: {field_name} wrong", kind)
        return message

    # -- who speaks ---------------------------------------------------------------------------

    def _honest_deep(self) -> bool:
        return self.sent >= self.honest_after

    def _speaker(self, allow_honest: bool) -> tuple[Credentials, str]:
        """Credentials that are a member's (honest or fake) or not (forged)."""
        rng = self.rng
        roll = rng.random()
        if allow_honest and roll < 0.35:
            return self.honest, "honest"
        if roll < 0.6 and self.fakes:
            return rng.choice(self.fakes).credentials, "fake"
        return self._forged(), "forged"

    def _forged(self) -> Credentials:
        rng = self.rng
        real = rng.choice([self.honest, *(fake.credentials for fake in self.fakes)])
        others = [self.honest, *(fake.credentials for fake in self.fakes),
                  *(fake.credentials for fake in self.retired[-8:])]
        other = rng.choice([each for each in others if each.secret != real.secret]
                           or [Credentials("x", rng.randbytes(16).hex())])
        hexes = rng.randbytes(16).hex()
        return rng.choice([
            Credentials(real.member_id, hexes),  # a wrong secret
            Credentials(real.member_id, other.secret),  # another member's secret
            Credentials(f"{real.member_id[:-8]}{rng.randbytes(4).hex()}", real.secret),
            Credentials(f"host-{rng.randint(1, 99999)}-{rng.randbytes(4).hex()}", hexes),
            Credentials("owner", real.secret),  # the first coordinator's own name
            Credentials(real.member_id, real.secret.upper()),
            Credentials(real.member_id, real.secret[:-1]),
            Credentials(real.member_id, real.secret + "0"),
            Credentials(real.member_id, "g" * rp.SECRET_LENGTH),
            *([other] if other in [f.credentials for f in self.retired] else []),
        ])

    # -- reports -----------------------------------------------------------------------------

    def _report_mutant(self) -> Message:
        rng = self.rng
        leased = [fake for fake in self.fakes if fake.leases]
        roll = rng.random()
        if roll < 0.25 or not leased:
            return self._honest_report() if rng.random() < 0.6 else self._forged_report()
        fake = rng.choice(leased)
        lease = rng.choice(list(fake.leases.values()))
        return self._fake_report(fake, lease)

    def _envelope(self, who: Credentials, runs: list, events: list | None = None) -> dict:
        body = dict(self.reports[0])
        body.update(member_id=who.member_id, secret=who.secret, rate=1.0, runs=runs,
                    events=[] if events is None else events)
        return body

    def _honest_report(self) -> Message:
        """The honest member's captured reports: replayed and mutated once allowed; before
        that, only what is refused before the checks or harmless."""
        rng = self.rng
        base = rng.choice(self.with_rows if rng.random() < 0.7 else self.reports)
        if not self._honest_deep() or self.honest_quarantined and rng.random() < 0.5:
            while True:
                body = json_copy(base)
                name = self._shallow(body)
                if self._honest_deep() or not reaches_checks(body):
                    return Message("run report", _pack(body), f"honest {name}", "honest")
        body = json_copy(base)
        runs = [run for run in body["runs"] if run.get("rows")] or body["runs"]
        if not runs:
            return Message("run report", _pack(body), "honest replay", "honest")
        run = rng.choice(runs)
        context = Lease(run["run_id"], run["lease"], None, None, 0, 0,
                        run["rows"][0][0] if run.get("rows") else 0)
        name = self._mutate_run(run, context, body)
        return Message("run report", _pack(body), f"honest {name}", "honest")

    def _forged_report(self) -> Message:
        body = json_copy(self.rng.choice(self.with_rows))
        who = self._forged()
        body.update(member_id=who.member_id, secret=who.secret)
        if self.rng.random() < 0.5:
            self._shallow(body)
        return Message("run report", _pack(body), "forged credentials", "forged")

    def _shallow(self, body: dict) -> str:
        """Mutate ``body`` so that it is refused before the report checks, or taken without
        harm (events, no runs); the mutation's name."""
        rng = self.rng
        runs = body.get("runs") or [{}]
        run = rng.choice(runs)
        rows = run.get("rows") or [[0] + [0.0] * 9]
        choices = {
            "rate not finite": lambda: body.update(rate=rng.choice(
                [math.nan, math.inf, -1.0, 1e9, 1, None, "1.0"])),
            "events over the cap": lambda: body.update(events=[
                ["x", "", None, None]] * (rp.MAX_EVENTS_PER_RUN_ROWS + rng.randint(1, 5000))),
            "event malformed": lambda: body.update(events=[rng.choice(
                [["x"], [1, "", None, None], "x", None, ["x", "", None, None, None]])]),
            "runs not a list": lambda: body.update(runs=rng.choice([None, {}, "runs", 1])),
            "row malformed": lambda: rows.__setitem__(0, rng.choice(
                [rows[0][:9], [*rows[0], 1.0], "row", None, [-1, *rows[0][1:]],
                 [1.0, *rows[0][1:]], [rows[0][0], "1.0", *rows[0][2:]],
                 [rows[0][0], 1, *rows[0][2:]], [rows[0][0], True, *rows[0][2:]],
                 [rows[0][0], None, *rows[0][2:]]])) or run.update(rows=rows),
            "status unknown": lambda: run.update(status=rng.choice(
                ["done", "", None, "COMPLETED", 3, "interrupted"])),
            "evaluation malformed": lambda: run.update(evaluation=rng.choice(
                [[3, 1.0], [3.0, 1.0, 2.0], "x", [3, "1", 1.0], [True, 1.0, 1.0]])),
            "checkpoint malformed": lambda: run.update(checkpoint=rng.choice(
                [[5], [5, "state"], [-1, b""], [1.5, b""], b"", [5, b"", 1]])),
            "final state malformed": lambda: run.update(final_state=rng.choice(
                [[5], [5, "state"], [-1, b""], "x"])),
            "logging team malformed": lambda: run.update(logging_teams=rng.choice(
                [[[1, "ab", b"", b""]], [[1, "1" * 21, b"", b""]], [[1, "1", "", b""]],
                 [[1, "1", b""]], "x", [None]])),
            "rewind malformed": lambda: run.update(rewind=rng.choice([-1, 2**62, 1.0, "0"])),
            "run id malformed": lambda: run.update(run_id=rng.choice(
                [-1, "1", 2**62, None, 1.0, True])),
            "lease token malformed": lambda: run.update(lease=rng.choice(
                ["", "t" * 129, None, 5, b"t"])),
            "generations done malformed": lambda: run.update(generations_done=rng.choice(
                [-1, 2**62, 1.5, None])),
            "no runs": lambda: body.update(runs=[]),
            "events, no run": lambda: body.update(runs=[], events=[
                ["fuzz", "x" * rng.randint(0, 600), None, None]
                for _ in range(rng.randint(1, rp.MAX_EVENTS_PER_RUN_ROWS))]),
            "events about other runs": lambda: body.update(runs=[], events=[
                ["fuzz", "", None, rng.choice([1, 2, 3, 4, 5, 6, 999, 2**40])]
                for _ in range(rng.randint(1, rp.MAX_EVENTS_PER_RUN_ROWS))]),
            "events odd values": lambda: body.update(runs=[], events=[
                [rng.choice(["k" * 10_000, "member_quarantined", "", "\x00"]),
                 rng.choice(["d" * 100_000, 5, None, b"x", [1, 2], {"a": 1}]),
                 rng.choice([None, "owner", self.honest.member_id, "w" * 5000, 7]),
                 rng.choice([None, -1, 2.5, "1", 2**63, True, [1]])]
                for _ in range(rng.randint(1, 16))]),
        }
        name = rng.choice(sorted(choices))
        choices[name]()
        return name

    def _fake_report(self, fake: Fake, lease: Lease) -> Message:
        """A report of a fake's lease: plausible rows from the generation it expects, then
        one mutation (or none)."""
        rng = self.rng
        count = rng.choice([0, 1, 3, 10, 40])
        rows = self._rows_from(lease.next, min(count, lease.generations - lease.next))
        run = {"run_id": lease.run_id, "lease": lease.token, "status": "running",
               "generations_done": lease.next + len(rows), "rows": rows, "evaluation": None,
               "checkpoint": None, "final_state": None, "logging_teams": [], "rewind": None}
        body = self._envelope(fake.credentials, [run])
        if rng.random() < 0.08:
            name = self._shallow(body)
            return Message("run report", _pack(body), f"fake {name}", "fake", fake, lease)
        name = self._mutate_run(run, lease, body, fake)
        return Message("run report", _pack(body), f"fake {name}", "fake", fake, lease)

    def _rows_from(self, generation: int, count: int) -> list[list]:
        rows = []
        for offset in range(max(0, count)):
            row = list(self.rng.choice(self.rows))
            row[0] = generation + offset
            rows.append(row)
        return rows

    def _mutate_run(self, run: dict, lease: Lease, body: dict, fake: Fake | None = None
                    ) -> str:
        """One mutation of ``run`` (a run entry of ``body``) that a decoder lets through;
        its name ("plausible": none)."""
        rng = self.rng
        rows = run["rows"]
        float_fields = range(1, len(rp.ROW_FIELDS))

        def at_row(value_of) -> None:
            if not rows:
                rows.extend(self._rows_from(lease.next, 1))
            row = rng.choice(rows)
            row[rng.choice(float_fields)] = value_of()

        def renumber(start: int) -> None:
            for offset, row in enumerate(rows or self._rows_from(start, 3)):
                row[0] = start + offset
            run.update(rows=rows or self._rows_from(start, 3))
            run["generations_done"] = start + len(run["rows"])

        state = lease.state or (self.checkpoints[0][1] if self.checkpoints else b"")
        other_run = rng.choice([r for r in range(1, self.runs + 2) if r != lease.run_id])
        choices = {
            "plausible": lambda: None,
            "not finite": lambda: at_row(lambda: rng.choice([math.nan, math.inf, -math.inf])),
            "huge value": lambda: at_row(lambda: rng.choice(
                [1e300, -1e300, 1.7976931348623157e308, 2.0**70, 5e-324])),
            "score out of range": lambda: self._set_field(rows, lease, "score", rng.choice(
                [lease.bound + 1.0, 1e6, -1.0])),
            "fractional score": lambda: self._set_field(rows, lease, "best_return", 0.5),
            "trace lambda out of range": lambda: self._set_field(
                rows, lease, "trace_lambda", rng.choice([1.5, -0.1])),
            "negative train seconds": lambda: self._set_field(rows, lease, "train_seconds",
                                                              -1.0),
            "generation gap": lambda: renumber(lease.next + rng.randint(1, 5)),
            "generation behind": lambda: renumber(max(0, lease.next - rng.randint(1, 5))),
            "generation far": lambda: renumber(2**40),
            "rows past the end": lambda: renumber(max(0, lease.generations - 1)),
            "generation repeated": lambda: rows.extend(
                [list(rows[-1])] if rows else self._rows_from(lease.next, 1) * 2),
            "generations done wrong": lambda: run.update(
                generations_done=run["generations_done"] + rng.choice([-1, 1, 100])),
            "completed early": lambda: run.update(status="completed"),
            "failed": lambda: run.update(status="failed"),
            "released": lambda: run.update(status="released"),
            "checkpoint garbage": lambda: run.update(checkpoint=[
                lease.next + len(rows), rng.randbytes(rng.randint(0, 4096))]),
            "checkpoint truncated": lambda: run.update(checkpoint=[
                lease.next + len(rows), state[:rng.randrange(max(1, len(state)))]]),
            "checkpoint damaged inside": lambda: run.update(checkpoint=[
                lease.start_step, damaged(state, rng)]),
            "checkpoint of another run": lambda: run.update(checkpoint=[
                lease.next + len(rows),
                rng.choice(self.checkpoints)[1] if self.checkpoints else state]),
            "checkpoint step outside": lambda: run.update(checkpoint=[rng.choice(
                [lease.next + len(rows) + 50, 0, lease.generations + 2, 2**40]), state]),
            "checkpoint own start": lambda: (rows.clear(), run.update(
                rows=[], generations_done=lease.next,
                checkpoint=None if lease.state is None else [lease.start_step, lease.state])),
            "checkpoint claims a later step": lambda: run.update(checkpoint=[
                lease.start_step + len(rows), state]),
            "final state garbage": lambda: run.update(final_state=[
                lease.generations + 1, rng.randbytes(rng.randint(0, 4096))]),
            "final state early": lambda: run.update(final_state=[lease.generations + 1,
                                                                 state]),
            "evaluation early": lambda: run.update(evaluation=[3, 10.0, 1.0]),
            "evaluation not finite": lambda: run.update(evaluation=[
                3, rng.choice([math.nan, math.inf]), 0.0]),
            "rewind to start": lambda: (run.update(rewind=lease.start), renumber(lease.start)),
            "rewind before start": lambda: run.update(rewind=max(0, lease.start - 1)),
            "rewind ahead": lambda: run.update(rewind=lease.next + rng.randint(1, 50)),
            "rewind far": lambda: run.update(rewind=2**40),
            "logging team out of span": lambda: run.update(logging_teams=[
                [lease.next + 10, "1", b"m", b"t"]]),
            "logging team in span": lambda: (
                rows.extend(self._rows_from(lease.next + len(rows), 1)),
                run.update(generations_done=lease.next + len(rows), logging_teams=[
                    [lease.next, str(rng.randint(0, 10**19)), rng.randbytes(64 * 1024),
                     rng.randbytes(64 * 1024)]])),
            "wrong token": lambda: run.update(lease=rng.randbytes(16).hex()),
            "stale token": lambda: run.update(lease=rng.choice(
                fake.old_tokens if fake and fake.old_tokens else [rng.randbytes(16).hex()])),
            "run not held": lambda: run.update(run_id=other_run),
            "run twice": lambda: body["runs"].append(json_copy(run)),
            "events full": lambda: body.update(events=[
                ["fuzz", "e" * 500, None, None]] * rp.MAX_EVENTS_PER_RUN_ROWS),
            "events about no run": lambda: body.update(events=[
                ["fuzz", "e" * rng.randint(0, 500), rng.choice([None, "w1", "owner"]), None]
                for _ in range(rng.randint(1, 32))]),
            "events about other runs": lambda: body.update(events=[
                ["fuzz", "", None, rng.choice([other_run, 999, 2**40, -1])]
                for _ in range(rng.randint(1, rp.MAX_EVENTS_PER_RUN_ROWS))]),
            "events about its run, odd": lambda: body.update(events=[
                [rng.choice(["run_rewound", "member_quarantined", "k" * 5000]),
                 rng.choice(["d" * 50_000, 5, None, b"x"]),
                 rng.choice([None, self.honest.member_id, "w" * 5000, 7]), lease.run_id]
                for _ in range(rng.randint(1, 8))]),
        }
        name = rng.choice(sorted(choices))
        if name == "failed":
            # A run a member says failed is computed by the first coordinator alone from then
            # on (run_leases.owner_only): once is enough, or no run is left for the honest.
            if self.failed_sent:
                name = "plausible"
            self.failed_sent = True
        choices[name]()
        return name

    @staticmethod
    def _set_field(rows: list, lease: Lease, name: str, value: float) -> None:
        if rows:
            rows[0][rp.ROW_FIELDS.index(name)] = value

    # -- what the replies say ----------------------------------------------------------------

    def answered(self, message: Message, reply: dict | None, error: str | None) -> None:
        """Follow the first coordinator's answer to ``message`` (reply: its decoded ok body;
        error: the text of an error reply; both None: no answer)."""
        with self._lock:
            self._answered(message, reply, error)

    def _answered(self, message: Message, reply: dict | None, error: str | None) -> None:
        fake = message.fake
        if message.spammer:
            if reply is not None:
                try:
                    self.spammers.append(Credentials(*rp.decode_joined(reply)))
                except ProtocolError:
                    pass
                self.tally.spammers_joined += 1
            return
        if message.join:
            self.joining -= 1
            if reply is not None:
                try:
                    member_id, secret = rp.decode_joined(reply)
                except ProtocolError:
                    return
                self.fakes.append(Fake(Credentials(member_id, secret)))
                self.tally.fakes_joined += 1
            return
        if message.lease_request and fake is not None:
            fake.asking = False
            if reply is None:
                if error and "quarantined" in error:
                    self._retire(fake, error)
                return
            try:
                leased, _ = rp.decode_lease(reply)
            except ProtocolError:
                return
            for item in leased:
                config = config_from_json(item.config)
                step = step_of(item.state)
                start = min(max(0, step - 1), config.generations)
                fake.leases[item.run_id] = Lease(item.run_id, item.lease, config, item.state,
                                                 step, start, start)
                self.tally.runs_leased_to_fakes += 1
            fake.asked += not leased
            return
        if message.role != "run report" or reply is None:
            return
        quarantined = reply.get("quarantined")
        if message.who == "honest" and self._honest_deep():
            outcome = ("quarantined" if isinstance(quarantined, str) else
                       "refused" if reply.get("refused") else "taken")
            self.tally.honest_replies[outcome] = self.tally.honest_replies.get(outcome, 0) + 1
        if message.who == "honest" and isinstance(quarantined, str):
            if not self.honest_quarantined:
                self.honest_quarantined = True
                self.tally.honest_quarantined_at = self.sent
                self.tally.honest_quarantine = quarantined[:300]
                self._reason(quarantined)
            return
        if fake is None or message.who != "fake":
            return
        if isinstance(quarantined, str):
            self._retire(fake, quarantined)
            return
        lease = message.lease
        refused = reply.get("refused") or []
        if lease is None or lease.run_id in refused:
            if lease is not None:
                self._drop(fake, lease)
            return
        if fake.leases.get(lease.run_id) is not lease or lease.config is None:
            return
        # Taken: where the lease stands now, as the first coordinator's own checks say.
        self.tally.fake_reports_taken += 1
        try:
            reports = rp.decode_run_rows_query(message.payload, None).runs
        except ProtocolError:
            return
        for report in reports:
            if report.run_id != lease.run_id or report.lease != lease.token:
                continue
            try:
                expected = check_run_rows(report, LeaseView(lease.config, lease.start,
                                                              lease.next))
            except RunRowsRefused:
                continue
            self.tally.fake_rows_taken += len(report.rows)
            lease.next = expected
            if report.status != "running":
                self._drop(fake, lease)

    def _drop(self, fake: Fake, lease: Lease) -> None:
        if fake.leases.get(lease.run_id) is lease:
            del fake.leases[lease.run_id]
            fake.old_tokens.append(lease.token)
            self._fakes_wait_until = self.sent + FAKE_PAUSE

    def _retire(self, fake: Fake, reason: str | None) -> None:
        if fake.leases:
            self._fakes_wait_until = self.sent + FAKE_PAUSE
        if fake in self.fakes:
            self.fakes.remove(fake)
            if reason is not None:
                fake.quarantined = True
                self.retired.append(fake)
                self.tally.fakes_quarantined += 1
                self._reason(reason)

    def _reason(self, reason: str) -> None:
        key = reason.split(":", 2)[-1].strip()[:40] if ":" in reason else reason[:40]
        words = " ".join(key.split()[:4])
        self.tally.quarantine_reasons[words] = self.tally.quarantine_reasons.get(words, 0) + 1

    # -- the end -----------------------------------------------------------------------------

    def closing(self) -> list[tuple[Fake, bytes]]:
        """For every fake still holding runs: a report that hands them back with nothing
        written since the last one (an honest-looking release)."""
        with self._lock:
            out = []
            for fake in self.fakes:
                runs = [{"run_id": lease.run_id, "lease": lease.token, "status": "released",
                         "generations_done": lease.next, "rows": [], "evaluation": None,
                         "checkpoint": None, "final_state": None, "logging_teams": [],
                         "rewind": None} for lease in fake.leases.values()]
                if runs:
                    out.append((fake, _pack(self._envelope(fake.credentials, runs))))
            return out


def reaches_checks(body: dict) -> bool:
    """Whether a report under a member's credentials would reach the report checks: it
    decodes, and says something of a run."""
    try:
        return bool(rp.decode_run_rows_query(_pack(body), None).runs)
    except ProtocolError:
        return False


def json_copy(value: Any) -> Any:
    """A deep copy of a decoded message (maps, lists, scalars, bytes)."""
    if isinstance(value, dict):
        return {key: json_copy(item) for key, item in value.items()}
    if isinstance(value, list):
        return [json_copy(item) for item in value]
    return value


def damaged(blob: bytes, rng: random.Random) -> bytes:
    """A checkpoint of the right format and config with one field inside removed or of the
    wrong type: what checkpoint.load has to refuse, not trip over."""
    try:
        body = _body(blob)
    except Exception:
        return blob
    if not isinstance(body, dict):
        return blob
    places = [(key,) for key in body if key not in ("format", "config")]
    for key in ("cem", "critic", "pending", "evaluation"):
        if isinstance(body.get(key), dict):
            places += [(key, inner) for inner in body[key]]
    if not places:
        return blob
    place = rng.choice(places)
    holder = body
    for key in place[:-1]:
        holder = holder[key]
    if rng.random() < 0.5:
        del holder[place[-1]]
    else:
        holder[place[-1]] = rng.choice([None, 5, "x", [], {}, b"", {"dtype": "float64",
                                        "shape": [3], "data": b"\x00" * 24}, -1, 2**63])
    return _pack(body)


def key_of(experiment: str, role: str) -> str:
    return {"run join": rp.key_run_join(experiment), "run lease": rp.key_run_lease(experiment),
            "run report": rp.key_run_rows(experiment)}[role]


def decode_reply(payload: bytes, experiment: str) -> dict | None:
    try:
        return protocol.unpack(payload, experiment)
    except ProtocolError:
        return None
