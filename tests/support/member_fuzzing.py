"""Fuzzing the member keys of a live first coordinator while an honest joined process works.

The harness of tests/service/test_member_key_fuzz.py and of ``python -m bench.fuzz --members``.

A real ``bfc-coordinator start`` (one rollout thread, one run in memory, a checkpoint every
second) computes a small sweep, and a real ``bfc-coordinator join`` (the same settings) leases
runs from it. A spy queryable on ``bfc/**`` captures what the joined process sends (its join,
lease requests and reports, with rows and checkpoints), and so its member id and secret. Then
:func:`member_attack` sends member_mutations.py's messages, 16 in flight, to the run join,
lease and report keys: well-formed lies under the honest process's credentials and under
those of members it joins itself (*fakes*), forged credentials, malformed joins and generic
mutants. Once its credentials may reach the checks, a listener on the report key
(:class:`Listener`) hears the honest process's reports, so that the mutants of its reports
name the leases it holds. What the honest process then meets is what the first coordinator
must do to it:

- once a mutant with its credentials breaks a rule, it is quarantined, its work undone, and
  it stops (exit code 2); a new ``bfc-coordinator join`` takes its place (once), so an honest
  process works during the whole attack;
- an *anchor* fake leases one run before the joined process starts and holds it until the
  messages are sent, with plausible rows of wrong values (a report every 2 s, so that its
  lease never stalls), then is caught (a NaN row): so the experiment cannot end while it is
  fuzzed, and a liar's rows, taken for as long as the attack lasts, must be undone exactly;
- once the messages are sent, each fake still holding a run hands it back (an honest-looking
  release with nothing new), and the experiment is left to finish.

The first coordinator runs with ``BFC_RUN_LEASE_SECONDS`` (:data:`LEASE_SECONDS`), so the runs
leased under the honest id by mutants (the process never knows of them) come back soon.

Figures (:class:`MemberFigures`): messages by key, speaker and mutation, replies, what the
fakes and the honest process went through, the database's ``events`` rows and bytes before and
after the attack and at the end, the first coordinator's RSS before, a second after and at its
peak, its exit code, the joined processes' exit codes, and whether the rows and evaluations
equal a reference computed with no attacker (``start --workers 1``, one process).
"""

from __future__ import annotations

import hashlib
import random
import sqlite3
import subprocess
import sys
import threading
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

import msgpack
import zenoh

from bfc.common import protocol
from bfc.common import run_protocol as rp
from bfc.coordinator.store.run_config import config_from_json
from tests.support.fuzzing import (
    IN_FLIGHT,
    REPLY_SECONDS,
    Sampler,
    Spy,
    _connect,
    _stop,
    _token,
    coordinator,
    events,
    free_port,
    rejected_count,
    status_kb,
)
from tests.support.member_mutations import (
    Credentials,
    Lease,
    MemberMutator,
    decode_reply,
    key_of,
    step_of,
)
from tests.support.processes import environment, generation_rows, wait_for

#: the sweep: two variants, ``runs`` seeds each, short runs
VARIANTS = "stepwise,no_critic"
#: the first coordinator and the joined processes: one rollout thread, one run in memory, a
#: checkpoint every second (so the reports carry checkpoints, and spans close)
PROCESS = ("--workers", "1", "--apply-threads", "1", "--max-active-runs", "1",
           "--checkpoint-seconds", "1")
LEASE_SECONDS = 8  #: BFC_RUN_LEASE_SECONDS of the first coordinator
ANCHOR_SECONDS = 2.0  #: between the anchor's reports (well under LEASE_SECONDS)
CAPTURE_SECONDS = 120.0
FINISH_SECONDS = 600.0


def sweep(runs: int, generations: int) -> tuple[str, ...]:
    return ("--variant", VARIANTS, "--runs", str(runs), "--generations", str(generations),
            "--seed", "11", "--evaluation-episodes", "3")


def join_process(port: int, log: Path) -> subprocess.Popen:
    command = [sys.executable, "-m", "bfc.coordinator.app", "join", "--connect",
               f"tcp/127.0.0.1:{port}", *PROCESS]
    return subprocess.Popen(command, stdout=open(log, "wb"), stderr=subprocess.STDOUT,
                            env=environment(), stdin=subprocess.DEVNULL)


def evaluations(db: Path) -> list[tuple]:
    with sqlite3.connect(db) as connection:
        return connection.execute(
            "select r.variant, r.seed, e.episodes, e.mean_return, e.sd_return from "
            "evaluations e join runs r on r.id = e.run_id order by 1, 2").fetchall()


def statuses(db: Path) -> dict[str, int]:
    with sqlite3.connect(db) as connection:
        return dict(connection.execute("select status, count(*) from runs group by status"))


def db_bytes(db: Path) -> int:
    return sum(path.stat().st_size for path in db.parent.glob(db.name + "*"))


@dataclass
class MemberFigures:
    command: str = ""
    messages: int = 0
    seconds: float = 0.0  #: sending the messages
    rate: float = 0.0  #: messages per second
    by_role: dict[str, int] = field(default_factory=dict)
    by_who: dict[str, int] = field(default_factory=dict)  #: honest, fake, forged, none
    by_mutation: dict[str, int] = field(default_factory=dict)
    replies: dict[str, int] = field(default_factory=dict)  #: ok / error / none
    members: dict = field(default_factory=dict)  #: member_mutations.Tally
    anchor_rows: int = 0  #: plausible lies the anchor had taken before it was caught
    anchor_quarantined: bool | None = None
    captured: dict[str, int] = field(default_factory=dict)
    #: the honest process's reports with rows heard while fuzzed (its latest leases)
    honest_reports_heard: int = 0
    harness_errors: list[str] = field(default_factory=list)
    honest_exits: list[int | None] = field(default_factory=list)  #: joined processes' codes
    coordinator_exit: int | None = None
    events_rows_before: int = 0  #: when the messages start
    events_rows_after: int = 0  #: when they are all sent
    events_rows: int = 0  #: at the end
    events: dict[str, int] = field(default_factory=dict)
    rejected_counted: int = 0
    db_bytes_before: int = 0
    db_bytes_after: int = 0
    db_bytes: int = 0  #: at the end (completed runs keep no checkpoint; the file is compacted)
    log_bytes: int = 0
    rss_before_kb: int = 0
    rss_after_kb: int = 0
    rss_peak_kb: int = 0  #: VmHWM: the peak over the process's life
    rss_fuzzing_peak_kb: int = 0  #: the highest VmRSS sampled (every 20 ms) while fuzzed
    rss_fuzzing_peak_at: int = 0
    statuses: dict[str, int] = field(default_factory=dict)
    generation_rows: int = 0
    rows_identical: bool | None = None
    evaluations_identical: bool | None = None
    finish_seconds: float = 0.0  #: from the last message to the first coordinator's exit
    wall_seconds: float = 0.0  #: the whole attack, the reference included


class Anchor:
    """A fake member that holds one run from the start of the experiment to the end of the
    attack, with plausible rows of wrong values, then is caught (a NaN row)."""

    def __init__(self, session: zenoh.Session, experiment: str) -> None:
        self.session, self.experiment = session, experiment
        self.credentials: Credentials | None = None
        self.lease: Lease | None = None
        self.rows = 0
        self.quarantined: bool | None = None
        self._rng = random.Random(7)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._work, daemon=True)

    def _ask(self, role: str, payload: bytes) -> dict | None:
        for reply in self.session.get(key_of(self.experiment, role), payload=payload,
                                      timeout=10):
            if reply.ok is not None:
                return decode_reply(reply.ok.payload.to_bytes(), self.experiment)
        return None

    def start(self, tries: int = 20) -> bool:
        """Join and lease a run; False if none could be leased."""
        reply = self._ask("run join", rp.encode_join(self.experiment, "anchor"))
        if reply is None:
            return False
        self.credentials = Credentials(*rp.decode_joined(reply))
        for _ in range(tries):
            reply = self._ask("run lease", rp.encode_lease_request(
                self.experiment, self.credentials.member_id, self.credentials.secret, 1))
            leased = rp.decode_lease(reply)[0] if reply is not None else []
            if leased:
                item = leased[0]
                config = config_from_json(item.config)
                step = step_of(item.state)
                start = min(max(0, step - 1), config.generations)
                self.lease = Lease(item.run_id, item.lease, config, item.state, step, start,
                                   start)
                self._thread.start()
                return True
            time.sleep(0.5)
        return False

    def _row(self, generation: int) -> list:
        """Values every check lets through (whole scores in range, finite values)."""
        score = float(self._rng.randint(0, 20))
        return [generation, score, None, self._rng.random(), 1.0 + self._rng.random(),
                score / 2, score, None, None, 0.01]

    def _report(self, rows: list[list]) -> dict | None:
        lease = self.lease
        run = rp.RunRows(lease.run_id, lease.token, generations_done=lease.next + len(rows),
                           rows=rows)
        return self._ask("run report", rp.encode_run_rows(
            self.experiment, self.credentials.member_id, 1.0, [run], [],
            secret=self.credentials.secret))

    def _work(self) -> None:
        while not self._stop.wait(ANCHOR_SECONDS):
            lease = self.lease
            if lease.next >= lease.generations - 1:
                continue  # keep one generation back: the run must not be completed
            reply = self._report([self._row(lease.next)])
            if reply is not None and not reply.get("refused") and not reply.get("quarantined"):
                lease.next += 1
                self.rows += 1

    def stop(self) -> None:
        self._stop.set()

    def catch(self) -> None:
        """Stop, and send the row that gets it caught."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
        if self.lease is None:
            return
        row = self._row(self.lease.next)
        row[1] = float("nan")
        reply = self._report([row])
        self.quarantined = reply is not None and isinstance(reply.get("quarantined"), str)


class Honest:
    """The honest ``bfc-coordinator join`` processes: one, and a new one each time the last
    one stopped because it was quarantined (exit code 2), ``replacements`` times at most."""

    def __init__(self, port: int, workdir: Path, replacements: int, serving) -> None:
        self.port, self.workdir, self.replacements = port, workdir, replacements
        self.serving = serving  #: whether the first coordinator still runs
        self.processes = [join_process(port, workdir / "joined-1.log")]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._watch, daemon=True)
        self._thread.start()

    def _watch(self) -> None:
        while not self._stop.wait(0.2):
            if (self.processes[-1].poll() == 2 and len(self.processes) <= self.replacements
                    and self.serving()):
                log = self.workdir / f"joined-{len(self.processes) + 1}.log"
                self.processes.append(join_process(self.port, log))

    def finish(self, timeout: float) -> list[int | None]:
        """Stop replacing; each one's exit code (None: it had to be killed)."""
        self._stop.set()
        self._thread.join()
        codes = []
        for process in self.processes:
            try:
                codes.append(process.wait(timeout))
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
                codes.append(None)
        return codes


class Listener:
    """Hears the honest process's run reports while it is fuzzed, on a session of its own,
    and hands each one with rows to the mutator (MemberMutator.refresh): its mutants then name
    the leases it holds now. The fuzzer's own messages under its name are told apart by their
    digest (:meth:`sent`)."""

    def __init__(self, port: int, experiment: str, mutator: MemberMutator) -> None:
        self.mutator = mutator
        self.marker = mutator.honest.member_id.encode()
        self.heard = 0
        self._sent: set[bytes] = set()
        self._lock = threading.Lock()
        self.session = _connect(port)
        self._queryable = self.session.declare_queryable(rp.key_run_rows(experiment),
                                                         self._on_query)

    def sent(self, payload: bytes) -> None:
        if self.marker in payload:
            with self._lock:
                self._sent.add(hashlib.blake2b(payload, digest_size=16).digest())

    def _on_query(self, query: zenoh.Query) -> None:
        try:
            payload = b"" if query.payload is None else query.payload.to_bytes()
        finally:
            query.drop()  # no reply: the first coordinator answers
        if self.marker not in payload:
            return
        digest = hashlib.blake2b(payload, digest_size=16).digest()
        with self._lock:
            if digest in self._sent:
                return
        try:
            if self.mutator.refresh([payload]):
                self.heard += 1
        except Exception:  # not ours to judge; the mutator keeps what it had
            pass

    def close(self) -> None:
        self._queryable.undeclare()
        self.session.close()
        self.session = None


def send(session: zenoh.Session, experiment: str, mutator: MemberMutator, count: int,
         figures: MemberFigures, listen=None) -> None:
    """Send ``count`` messages, IN_FLIGHT at a time, each reply handed to the mutator;
    ``listen()`` before each: the Listener to tell of it, or None."""
    slots = threading.Semaphore(IN_FLIGHT)
    lock = threading.Lock()
    by_role: Counter[str] = Counter()
    by_who: Counter[str] = Counter()
    replies: Counter[str] = Counter()

    def finished(message, got) -> None:
        kind, payload = got[0] if got else ("none", b"")
        try:
            body = decode_reply(payload, experiment) if payload else None
            if kind == "ok":
                mutator.answered(message, body, None)
            else:
                reason = body.get("reason") if isinstance(body, dict) else None
                mutator.answered(message, None, reason if isinstance(reason, str) else None)
        except Exception as error:  # the harness's own fault: shown in the figures
            with lock:
                if len(figures.harness_errors) < 20:
                    figures.harness_errors.append(f"{message.mutation}: {error!r}")
        with lock:
            replies[kind] += 1
        slots.release()

    started = time.monotonic()
    for sent in range(1, count + 1):
        listener = listen() if listen is not None else None
        message = mutator.next()
        if listener is not None:
            listener.sent(message.payload)
        slots.acquire()
        got: list = []

        def on_reply(reply: zenoh.Reply, got=got) -> None:
            if reply.ok is not None:
                got.append(("ok", reply.ok.payload.to_bytes()))
            else:
                got.append(("error", reply.err.payload.to_bytes() if reply.err else b""))

        session.get(key_of(experiment, message.role),
                    zenoh.handlers.Callback(on_reply, lambda m=message, g=got: finished(m, g)),
                    payload=message.payload, timeout=REPLY_SECONDS)
        by_role[message.role] += 1
        by_who[message.who] += 1
        figures.messages = sent
    for _ in range(IN_FLIGHT):
        slots.acquire()
    figures.seconds = round(time.monotonic() - started, 2)
    figures.rate = round(count / max(figures.seconds, 1e-9))
    figures.by_role, figures.by_who = dict(by_role), dict(by_who)
    figures.replies = dict(replies)
    figures.by_mutation = dict(sorted(mutator.by_mutation.items()))


def honest_only(captured: dict[str, list[bytes]], anchor: str) -> dict[str, list[bytes]]:
    """The captured messages but the anchor's (the spy hears this process's queries too)."""
    def honest(payload: bytes) -> bool:
        body = msgpack.unpackb(payload, raw=False, strict_map_key=False)
        return body.get("member_id") != anchor and body.get("label") != "anchor"
    return {kind: [p for p in payloads if honest(p)] for kind, payloads in captured.items()}


def captured_enough(spy: Spy, anchor: str) -> bool:
    """The honest process's lease request, and its reports with rows of which one carries a
    checkpoint."""
    captured = honest_only({kind: spy.payloads(kind) for kind in ("run_lease_request",
                                                                   "run_report")}, anchor)
    if not all(captured.values()):
        return False
    runs = [run for payload in captured["run_report"]
            for run in msgpack.unpackb(payload, raw=False).get("runs", ())]
    return (sum(1 for run in runs if run.get("rows")) >= 3
            and any(run.get("checkpoint") for run in runs))


def member_attack(workdir: Path, messages: int = 10_000, runs: int = 3, generations: int = 200,
                  seed: int = 0, reference: bool = True, replacements: int = 1
                  ) -> MemberFigures:
    """The attack in ``workdir`` (see the module's docstring) and its figures."""
    figures = MemberFigures()
    began = time.monotonic()
    db, log = workdir / "attacked.db", workdir / "first.log"
    port = free_port()
    experiment_runs = sweep(runs, generations)
    first = coordinator(db, port, None, *PROCESS, log=log, run=experiment_runs,
                        env={"BFC_RUN_LEASE_SECONDS": str(LEASE_SECONDS)})
    figures.command = " ".join(first.args[2:])
    session = None
    honest = None
    anchor = None
    reference_process = None
    try:
        session = _connect(port)
        spy = Spy(session, keep=64)
        experiment = _token(session, protocol.COORDINATOR_DISCOVERY_KEY).split("/")[1]
        anchor = Anchor(session, experiment)
        if not anchor.start():
            raise RuntimeError("the anchor leased no run")
        honest = Honest(port, workdir, replacements, lambda: first.poll() is None)
        if not wait_for(lambda: captured_enough(spy, anchor.credentials.member_id),
                        CAPTURE_SECONDS):
            raise RuntimeError(f"captured only {({k: spy.count(k) for k in spy.captured})}")
        captured = honest_only(spy.close(), anchor.credentials.member_id)
        figures.captured = {kind: len(payloads) for kind, payloads in captured.items()}
        mutator = MemberMutator(captured, experiment, seed, messages, runs=2 * runs)

        figures.events_rows_before = sum(events(db).values())
        figures.db_bytes_before = db_bytes(db)
        figures.rss_before_kb = status_kb(first.pid, "VmRSS")
        listening: list[Listener] = []

        def listen() -> Listener | None:
            """From the message on which the honest credentials may reach the checks until
            they are quarantined, a Listener (its session costs the first coordinator a copy
            of every report, so not longer)."""
            if not listening and mutator.sent + 1 >= mutator.honest_after:
                listening.append(Listener(port, experiment, mutator))
            elif listening and mutator.honest_quarantined and listening[0].session:
                figures.honest_reports_heard = listening[0].heard
                listening[0].close()
            return listening[0] if listening and listening[0].session else None

        try:
            with Sampler(first.pid, lambda: figures.messages) as sampler:
                send(session, experiment, mutator, messages, figures, listen)
        finally:
            if listening and listening[0].session:
                figures.honest_reports_heard = listening[0].heard
                listening[0].close()
        figures.rss_fuzzing_peak_kb, figures.rss_fuzzing_peak_at = sampler.peak, sampler.at
        if first.poll() is not None:
            raise RuntimeError(f"the first coordinator exited while it was fuzzed "
                               f"({first.returncode}): {log.read_text()[-3000:]}")
        fuzzed = time.monotonic()
        anchor.catch()
        figures.anchor_rows, figures.anchor_quarantined = anchor.rows, anchor.quarantined
        for _, payload in mutator.closing():
            list(session.get(rp.key_run_rows(experiment), payload=payload, timeout=10))
        figures.members = asdict(mutator.tally)
        figures.events_rows_after = sum(events(db).values())
        figures.db_bytes_after = db_bytes(db)
        time.sleep(1.0)  # let the last big payloads go
        figures.rss_after_kb = status_kb(first.pid, "VmRSS")
        figures.rss_peak_kb = status_kb(first.pid, "VmHWM")
        plain = workdir / "reference.db"
        reference_process = (coordinator(plain, free_port(), None, "--workers", "1",
                                         run=experiment_runs) if reference else None)
        try:
            figures.coordinator_exit = first.wait(FINISH_SECONDS)
        except subprocess.TimeoutExpired:
            figures.coordinator_exit = None
        figures.finish_seconds = round(time.monotonic() - fuzzed, 1)
        figures.honest_exits = honest.finish(60)
        if reference_process is not None:
            if reference_process.wait(FINISH_SECONDS) != 0:
                raise RuntimeError("the reference run failed")
    finally:
        if anchor is not None:
            anchor.stop()
        if session is not None:
            session.close()
        if honest is not None and not figures.honest_exits:
            honest.finish(0)
        _stop(first, reference_process)
    figures.events = events(db)
    figures.events_rows = sum(figures.events.values())
    figures.rejected_counted = rejected_count(db)
    figures.db_bytes = db_bytes(db)
    figures.log_bytes = log.stat().st_size
    figures.statuses = statuses(db)
    attacked = generation_rows(db)
    figures.generation_rows = len(attacked)
    if reference:
        figures.rows_identical = (attacked == generation_rows(plain)
                                  and len(attacked) == 2 * runs * generations)
        figures.evaluations_identical = evaluations(db) == evaluations(plain)
    figures.wall_seconds = round(time.monotonic() - began, 1)
    return figures
