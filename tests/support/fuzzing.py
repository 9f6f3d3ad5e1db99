"""Fuzzing a live coordinator: real messages captured from a run, mutated, sent to every key.

The harness of tests/service/test_mutated_messages.py and of ``python -m bench.fuzz`` (which
imports it from here: tests do not import bench).

A real ``bfc-coordinator start`` (``--procs 2``: it starts one joined process, which leases the
second run) serves a run to a real ``bfc-worker`` over Zenoh on a free loopback port
(:class:`Target`). A spy queryable on ``bfc/**`` records the messages the worker and the joined
process send (work requests, results, run lease requests, run reports), and a status reply;
then the spy leaves and :func:`fuzz` sends mutations of them (mutations.py) as Zenoh ``get``
queries to the work, result and status keys, the run lease and report keys, and the joined
process's own work and result keys, and the run join key, a few at once. Mutants that the
project's own decoders accept on their key are not sent: a well-formed work request, join,
lease request or report under a real id (and, for a member, with its secret) is batch or lease
theft, not a malformed message, and the lease tokens and members' secrets are the answer to
that. (tests/support/member_fuzzing.py sends those: well-formed messages of members, lying.)

Figures (:class:`Figures`): messages sent and their rate, replies by kind, the database's
``events`` rows and bytes, the coordinator's log, and its RSS (``/proc/PID/status``) before
the fuzzing, a second after it, and at its peak (sampled every 20 ms while fuzzed; VmHWM over
its life). :func:`attack` is the bench's whole measurement: it also lets the runs complete and
compares their rows with a reference run of the same config (``--workers 1``, one process).
"""

from __future__ import annotations

import os
import signal
import socket
import sqlite3
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from bfc.common import protocol, zenoh_sessions
from bfc.common import run_protocol as rp
from tests.support.mutations import Mutator, accepted_on, roles
from tests.support.processes import wait_for

#: the run under attack: two short stepwise runs (the first coordinator and the joined one
#: compute one each), long enough to outlast the fuzzing
RUN = ("--variant", "stepwise", "--runs", "2", "--seed", "11", "--evaluation-episodes", "3")
ATTACKED = ("--workers", "0", "--procs", "2", "--max-active-runs", "1", "--apply-threads", "1")
IN_FLIGHT = 16  #: fuzz queries in flight at once
CAPTURE_MORE_SECONDS = 15.0
REPLY_SECONDS = 3.0


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def status_kb(pid: int, field_name: str) -> int:
    """A field of /proc/PID/status in kB (VmRSS: resident now; VmHWM: its peak)."""
    with open(f"/proc/{pid}/status") as status:
        for line in status:
            if line.startswith(field_name + ":"):
                return int(line.split()[1])
    raise KeyError(field_name)


def coordinator(db: Path, port: int, generations: int | None, *extra: str,
                log: Path | None = None, run: tuple[str, ...] = RUN,
                own_group: bool = False, env: dict[str, str] | None = None
                ) -> subprocess.Popen:
    """``bfc-coordinator start`` of ``run`` (``--generations`` unless None); ``own_group``:
    in a process group of its own (with its joined processes), for a Ctrl-C to all of it;
    ``env``: more environment variables (service/settings.py)."""
    command = [sys.executable, "-m", "bfc.coordinator.app", "start", "--db", str(db),
               "--listen", f"tcp/127.0.0.1:{port}", "--quiet",
               *(() if generations is None else ("--generations", str(generations))),
               *run, *extra]
    return subprocess.Popen(command, stdout=open(log, "wb") if log else subprocess.DEVNULL,
                            stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})},
                            start_new_session=own_group)


def worker(port: int, log: Path) -> subprocess.Popen:
    command = [sys.executable, "-m", "bfc.workers.cli", "--connect", f"tcp/127.0.0.1:{port}",
               "--quiet"]
    return subprocess.Popen(command, stdout=open(log, "wb"), stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, env=os.environ.copy())


def rows(db: Path) -> list[tuple]:
    """Every deterministic column of every generations row (train_seconds is not)."""
    with sqlite3.connect(db) as connection:
        return connection.execute(
            "select r.variant, r.seed, g.generation, g.score, g.trace_lambda, g.mean_fitness, "
            "g.best_fitness, g.mean_return, g.best_return, g.critic_f, g.critic_error "
            "from generations g join runs r on r.id = g.run_id order by 1, 2, 3").fetchall()


def events(db: Path) -> dict[str, int]:
    with sqlite3.connect(db) as connection:
        return dict(connection.execute("select kind, count(*) from events group by kind"))


def rejected_count(db: Path) -> int:
    """Rejected messages the events rows sum up (each row counts many)."""
    with sqlite3.connect(db) as connection:
        return int(connection.execute(
            "select coalesce(sum(json_extract(detail, '$.count')), 0) from events "
            "where kind = 'rejected_messages'").fetchone()[0])


class Spy:
    """A queryable on ``bfc/**`` that keeps the first few payloads of every message type."""

    def __init__(self, session: zenoh.Session, keep: int = 4) -> None:
        self.keep = keep
        self.captured: dict[str, list[bytes]] = {}
        self._lock = threading.Lock()
        self._queryable = session.declare_queryable("bfc/**", self._on_query)

    def _on_query(self, query: zenoh.Query) -> None:
        try:
            payload = b"" if query.payload is None else query.payload.to_bytes()
            kind = protocol.unpack(payload, None)["type"] if payload else None
        except Exception:  # not ours to judge: keep only what parses
            kind = None
        finally:
            query.drop()  # no reply: the real coordinator answers
        if kind is not None:
            with self._lock:
                kept = self.captured.setdefault(kind, [])
                if len(kept) < self.keep:
                    kept.append(payload)

    def has(self, *kinds: str) -> bool:
        with self._lock:
            return all(kind in self.captured for kind in kinds)

    def count(self, kind: str) -> int:
        with self._lock:
            return len(self.captured.get(kind, ()))

    def payloads(self, kind: str) -> list[bytes]:
        with self._lock:
            return list(self.captured.get(kind, ()))

    def close(self) -> dict[str, list[bytes]]:
        self._queryable.undeclare()
        return self.captured


class Sampler:
    """The highest VmRSS of a process, sampled every 20 ms on a thread, and when it was."""

    def __init__(self, pid: int, progress) -> None:
        self.pid, self.progress = pid, progress
        self.peak, self.at = 0, 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)

    def _sample(self) -> None:
        while not self._stop.wait(0.02):
            try:
                rss = status_kb(self.pid, "VmRSS")
            except (OSError, KeyError):
                return
            if rss > self.peak:
                self.peak, self.at = rss, self.progress()

    def __enter__(self) -> Sampler:
        self._thread.start()
        return self

    def __exit__(self, *_) -> None:
        self._stop.set()
        self._thread.join()


@dataclass
class Figures:
    messages: int = 0
    skipped_as_valid: int = 0  #: mutants the decoders accepted on their key: not sent
    seconds: float = 0.0
    rate: float = 0.0  #: messages per second
    replies: dict[str, int] = field(default_factory=dict)  #: ok / error / none (dropped)
    unanswered: dict[str, int] = field(default_factory=dict)  #: "role: mutation" -> none
    by_role: dict[str, int] = field(default_factory=dict)
    by_mutation: dict[str, int] = field(default_factory=dict)
    captured: dict[str, int] = field(default_factory=dict)  #: base messages, by type
    rss_before_kb: int = 0
    rss_after_kb: int = 0
    rss_peak_kb: int = 0  #: VmHWM at the end: the peak over the process's life
    rss_fuzzing_peak_kb: int = 0  #: the highest VmRSS sampled (every 20 ms) while fuzzed
    rss_fuzzing_peak_at: int = 0  #: how many messages had been sent then
    member_rss_after_kb: int = 0
    coordinator_exit: int | None = None
    events: dict[str, int] = field(default_factory=dict)
    events_rows: int = 0
    rejected_counted: int = 0  #: the sum of the rejected_messages rows' counts
    db_bytes: int = 0
    log_bytes: int = 0  #: the coordinator's own log (its stderr)
    rows_identical: bool | None = None
    run_seconds: float = 0.0


def fuzz(session: zenoh.Session, keys: dict[str, str], mutator: Mutator, count: int,
         figures: Figures) -> None:
    """Send ``count`` mutants, ``IN_FLIGHT`` at a time; count their replies."""
    slots = threading.Semaphore(IN_FLIGHT)
    lock = threading.Lock()

    def answered(kind: str, role: str, mutation: str) -> None:
        with lock:
            figures.replies[kind] = figures.replies.get(kind, 0) + 1
            if kind == "none":
                name = f"{role}: {mutation}"
                figures.unanswered[name] = figures.unanswered.get(name, 0) + 1

    started = time.monotonic()
    sent = 0
    while sent < count:
        role, payload, mutation = mutator.next()
        if accepted_on(role, payload, mutator):
            figures.skipped_as_valid += 1
            continue
        slots.acquire()
        got = []

        def on_reply(reply: zenoh.Reply, got=got) -> None:
            got.append("ok" if reply.ok is not None else "error")

        def on_done(got=got, role=role, mutation=mutation) -> None:
            answered(got[0] if got else "none", role, mutation)
            slots.release()

        session.get(keys[role], zenoh.handlers.Callback(on_reply, on_done),
                    payload=payload, timeout=REPLY_SECONDS)
        sent += 1
        figures.messages = sent
        figures.by_role[role] = figures.by_role.get(role, 0) + 1
        figures.by_mutation[mutation] = figures.by_mutation.get(mutation, 0) + 1
    for _ in range(IN_FLIGHT):  # wait for the last answers
        slots.acquire()
    figures.seconds = round(time.monotonic() - started, 2)
    figures.rate = round(sent / max(figures.seconds, 1e-9))


class Target:
    """A coordinator under attack, in ``workdir``: ``attacked.db``, ``coordinator.log``,
    ``worker.log``. :meth:`start` starts it and its worker and captures the base messages;
    :meth:`fuzz` sends the mutants; :meth:`close` stops whatever still runs."""

    def __init__(self, workdir: Path, generations: int | None, *arguments: str,
                 run: tuple[str, ...] = RUN, own_group: bool = False) -> None:
        self.workdir = workdir
        self.db, self.log = workdir / "attacked.db", workdir / "coordinator.log"
        self.port = free_port()
        self.process = coordinator(self.db, self.port, generations, *(arguments or ATTACKED),
                                   log=self.log, run=run, own_group=own_group)
        self.rollout: subprocess.Popen | None = None
        self.session: zenoh.Session | None = None
        self.captured: dict[str, list[bytes]] = {}
        self.experiment = self.member = ""

    def start(self, capture_more_seconds: float = CAPTURE_MORE_SECONDS,
              more: Callable[[Spy], bool] | None = None) -> None:
        """Connect, start the worker and capture at least one message of each type, then
        more until ``more(spy)`` holds (three run reports if None), for at most
        ``capture_more_seconds``."""
        self.session = _connect(self.port)
        spy = Spy(self.session)
        self.rollout = worker(self.port, self.workdir / "worker.log")
        self.experiment = _token(self.session, protocol.COORDINATOR_DISCOVERY_KEY).split("/")[1]
        self.member = _token(self.session,
                             f"bfc/{self.experiment}/members/*").rsplit("/", 1)[-1]
        if not wait_for(lambda: spy.has("work_request", "result", "run_lease_request",
                                        "run_report"), 60):
            raise RuntimeError(f"captured only {sorted(spy.captured)}")
        # a few more of each: the joined process's first report has only events, the later
        # ones carry rows (once it computes its run)
        more = more or (lambda spy: spy.count("run_report") >= 3)
        wait_for(lambda: more(spy), capture_more_seconds)
        self.captured = spy.close()
        if "run_join" not in self.captured:  # the joined process asked before the spy was up
            self.captured["run_join"] = [rp.encode_join(self.experiment, "fuzz-host-1")]
        for reply in self.session.get(protocol.key_status(self.experiment), timeout=5):
            if reply.ok is not None:
                self.captured["status"] = [reply.ok.payload.to_bytes()]

    def fuzz(self, figures: Figures, messages: int, seed: int = 0) -> None:
        """Send ``messages`` mutants while sampling the coordinator's RSS; the figures of the
        captured messages, of the replies and of its RSS before, while and a second after."""
        figures.captured = {kind: len(payloads) for kind, payloads in self.captured.items()}
        mutator = Mutator(self.captured, self.experiment, seed)
        keys = roles(self.experiment, self.member)
        figures.rss_before_kb = status_kb(self.process.pid, "VmRSS")
        with Sampler(self.process.pid, lambda: figures.messages) as sampler:
            fuzz(self.session, keys, mutator, messages, figures)
        figures.rss_fuzzing_peak_kb, figures.rss_fuzzing_peak_at = sampler.peak, sampler.at
        if self.process.poll() is not None:
            raise RuntimeError("the coordinator exited while it was fuzzed")
        time.sleep(1.0)  # let the last big payloads go
        figures.rss_after_kb = status_kb(self.process.pid, "VmRSS")
        figures.rss_peak_kb = status_kb(self.process.pid, "VmHWM")
        figures.member_rss_after_kb = _member_rss(self.process.pid)

    def interrupt(self, timeout: float = 120) -> int:
        """Ctrl-C to the coordinator and its joined process (``own_group``); its exit code."""
        os.killpg(self.process.pid, signal.SIGINT)
        return self.process.wait(timeout)

    def close(self) -> None:
        if self.session is not None:
            self.session.close()
            self.session = None
        _stop(self.process, self.rollout)

    def measure(self, figures: Figures) -> None:
        """The figures of the database and the log (once the coordinator is stopped)."""
        figures.events = events(self.db)
        figures.events_rows = sum(figures.events.values())
        figures.rejected_counted = rejected_count(self.db)
        figures.db_bytes = sum(path.stat().st_size for path in self.workdir.glob("attacked.db*"))
        figures.log_bytes = self.log.stat().st_size


def attack(workdir: Path, messages: int = 10_000, generations: int = 1500, seed: int = 0,
           reference: bool = True) -> Figures:
    """Run the attack in ``workdir`` and return its figures (see the module's docstring)."""
    figures = Figures()
    started = time.monotonic()
    target = Target(workdir, generations)
    try:
        target.start()
        target.fuzz(figures, messages, seed)
        figures.coordinator_exit = target.process.wait(600)
        figures.run_seconds = round(time.monotonic() - started, 1)
    finally:
        target.close()
    target.measure(figures)
    if reference:
        plain = workdir / "reference.db"
        done = coordinator(plain, free_port(), generations, "--workers", "1").wait(600)
        if done != 0:
            raise RuntimeError(f"the reference run exited with {done}")
        figures.rows_identical = (rows(target.db) == rows(plain)
                                  and len(rows(target.db)) == 2 * generations)
    return figures


def _connect(port: int) -> zenoh.Session:
    """A client session as soon as the coordinator listens (before its runs start)."""
    if not wait_for(lambda: _listening(port), 120, interval=0.1):
        raise RuntimeError("the coordinator never listened")
    return zenoh.open(zenoh_sessions.session_config("client", f"tcp/127.0.0.1:{port}"))


def _listening(port: int) -> bool:
    with socket.socket() as probe:
        probe.settimeout(0.2)
        return probe.connect_ex(("127.0.0.1", port)) == 0


def _token(session: zenoh.Session, key: str) -> str:
    """The key of the first liveliness token on ``key`` (waiting for one)."""
    found: list[str] = []

    def look() -> bool:
        found.extend(str(reply.ok.key_expr) for reply in
                     session.liveliness().get(key, timeout=1) if reply.ok is not None)
        return bool(found)

    if not wait_for(look, 120, interval=0.2):
        raise RuntimeError(f"no liveliness token on {key}")
    return found[0]


def _children(parent: int) -> list[int]:
    try:
        return [int(pid) for pid in
                Path(f"/proc/{parent}/task/{parent}/children").read_text().split()]
    except (OSError, ValueError):
        return []


def _member_rss(parent: int) -> int:
    try:
        return sum(status_kb(child, "VmRSS") for child in _children(parent))
    except (OSError, KeyError):
        return 0


def _stop(process: subprocess.Popen, rollout: subprocess.Popen | None) -> None:
    """After a failure: SIGTERM lets the coordinator stop its joined process; then kill
    whatever is left, that process included."""
    members = _children(process.pid)
    for child in (process, rollout):
        if child is not None and child.poll() is None:
            child.terminate()
            try:
                child.wait(20)
            except subprocess.TimeoutExpired:
                child.kill()
                child.wait()
    for pid in members:
        try:
            os.kill(pid, 9)
        except ProcessLookupError:
            pass
