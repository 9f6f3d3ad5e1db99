"""The worker loop: pull a batch, roll it out, return the trajectories (docs/design.md §2.4).

A worker keeps no state that matters: the batch carries the policies and the seeds. It finds
its coordinator through the coordinator's liveliness token (``bfc/*/coordinator``), among
every one in view or only the one of the experiment it was pinned to (choice.py), announces
itself with its own token, and asks for work with long-polling ``get`` queries that carry its
rollout code's digest (a coordinator with other code refuses it). A batch comes under a lease
token, which its result or failure echoes. A coordinator that does not answer, or refuses, is
backed off with jitter while the others are tried; if none is left the worker waits for one
to come back (a resumed coordinator, for example) unless it was told to exit.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
import traceback
import uuid
from dataclasses import dataclass

import msgpack
import numpy as np

from bfc.common import protocol
from bfc.common import run_protocol as rp
from bfc.common.batch_rollout import roll_out
from bfc.common.domain import rollout
from bfc.common.errors import ProtocolError
from bfc.common.interrupts import compiling
from bfc.common.numba_cache import kernel_version
from bfc.workers.choice import CoordinatorChoice
from bfc.workers.zenoh_edge import WorkerEdge

log = logging.getLogger("bfc.worker")
#: how many times a result is sent when its answer does not arrive
RESULT_ATTEMPTS = 3


@dataclass
class WorkerSettings:
    experiment: str | None = None  #: serve this experiment only; None = discover
    exit_on_stop: bool = True  #: exit when the coordinator says its runs are done
    idle_exit_seconds: float | None = None  #: exit after this long without a coordinator
    request_timeout_seconds: float = 10.0  #: longer than the coordinator's hold time
    #: exit when this process is no longer our parent (local workers of a coordinator that died)
    parent_pid: int | None = None


def new_worker_id() -> str:
    host = socket.gethostname().replace("/", "-")[:40] or "host"
    return f"{host}-{os.getpid()}-{uuid.uuid4().hex[:6]}"


def warm_up() -> None:
    """Compile the rollout kernel (or load it from numba's cache) before taking work, so the
    first batch is not charged the compile time and does not overrun its deadline."""
    populations = np.full((4, 1, 80, 5), 0.2, dtype=np.float32)
    targets = np.full((4, 1, 80, 4), 0.25, dtype=np.float32)
    members = np.zeros((1, 4), dtype=np.int64)
    with compiling():
        rollout(populations, targets, members, members, np.zeros(1, dtype=np.uint64), 0)


def _error_text(payload: bytes) -> str | None:
    """The reason in a coordinator's error reply, whatever its protocol version; None for
    Zenoh's own errors (a timeout) and anything else."""
    try:
        body = msgpack.unpackb(payload, raw=False)
    except Exception:  # not msgpack: zenoh's own text, or garbage
        return None
    if isinstance(body, dict) and isinstance(body.get("reason"), str):
        return body["reason"][:500]
    return None


class Worker:
    def __init__(
        self, session, options: WorkerSettings, worker_id: str | None = None
    ) -> None:
        self.session = session  #: the Zenoh session (zenoh_edge.open_session)
        self.edge = WorkerEdge(session)
        self.options = options
        self.worker_id = worker_id or new_worker_id()
        self.stop = threading.Event()
        self.batches_done = 0
        self._token = None  # this worker's liveliness token while it serves an experiment
        self._experiment: str | None = None
        #: whom to ask for work: the first coordinator (None) and the joined processes
        self._servers: list[str | None] = [None]
        self._current = 0
        self._servers_seen = 0.0
        self.choice = CoordinatorChoice(options.experiment)
        self.refusal: str | None = None  #: why a pinned coordinator refused this worker

    def run(self) -> None:
        """Serve until told to stop (``stop`` message or :attr:`stop` set)."""
        last_contact = time.monotonic()
        try:
            while not self.stop.is_set():
                if self.options.parent_pid is not None and os.getppid() != self.options.parent_pid:
                    log.warning("parent coordinator %d is gone; exiting", self.options.parent_pid)
                    return
                experiment = self._find_experiment()
                if experiment is None:
                    idle = self.options.idle_exit_seconds
                    if idle is not None and time.monotonic() - last_contact > idle:
                        log.info("no coordinator for %.0f s; exiting", idle)
                        return
                    self.stop.wait(self.choice.next_try(time.monotonic()))
                    continue
                answer = self._ask_for_work(experiment)
                if answer in ("lost", "refused"):
                    delay = self.choice.failed(experiment, time.monotonic())
                    log.warning("trying the coordinator of %s again in %.1f s", experiment,
                                delay)
                    self._leave()
                    if answer == "refused" and self.options.experiment is not None:
                        return  # pinned to it: nothing else to serve (self.refusal says why)
                    continue
                last_contact = time.monotonic()
                self.choice.answered(experiment)
                if answer == "stop":
                    if self.options.exit_on_stop:
                        return
                    self._leave()
                    self.stop.wait(1.0)
        finally:
            self._leave()

    # -- discovery -------------------------------------------------------------------------------

    def _find_experiment(self) -> str | None:
        if self._experiment is not None:
            return self._experiment
        wanted = self.options.experiment
        key = protocol.key_coordinator(wanted) if wanted else protocol.COORDINATOR_DISCOVERY_KEY
        found = []
        for token_key in self.edge.token_keys(key):
            try:
                found.append(protocol.experiment_from_coordinator_key(token_key))
            except ProtocolError:
                continue  # a token that is not a coordinator's: ignore it
        experiment = self.choice.pick(found, time.monotonic())
        if experiment is None:
            return None
        self._experiment = experiment
        self._token = self.edge.declare_token(protocol.key_worker(self._experiment,
                                                                  self.worker_id))
        log.info("worker %s serving experiment %s", self.worker_id, self._experiment)
        return self._experiment

    def _leave(self) -> None:
        if self._token is not None:
            self._token.undeclare()
            self._token = None
        self._experiment = None
        self._servers, self._current, self._servers_seen = [None], 0, 0.0

    # -- work ------------------------------------------------------------------------------------

    def _refresh_servers(self, experiment: str) -> None:
        """Every 5 s: the joined coordinator processes of the experiment (by their liveliness
        tokens), which also hand out batches, each on its own key."""
        now = time.monotonic()
        if now - self._servers_seen < 5.0:
            return
        self._servers_seen = now
        members = {key.rsplit("/", 1)[-1]
                   for key in self.edge.token_keys(rp.key_members(experiment))}
        servers: list[str | None] = [None, *sorted(members)]
        if servers != self._servers:
            self._servers, self._current = servers, 0

    def _ask_for_work(self, experiment: str) -> str:
        """One work request, to the first coordinator or a joined process in turn; returns
        'batch', 'idle', 'stop' or 'lost'."""
        self._refresh_servers(experiment)
        server = self._servers[self._current % len(self._servers)]
        request = protocol.encode_work_request(experiment, self.worker_id, kernel_version())
        replies = list(self.edge.ask(protocol.key_work(experiment, server), request,
                                     self.options.request_timeout_seconds))
        answers = [reply.ok for reply in replies if reply.ok is not None]
        if not answers and server is not None:  # a joined process went away: ask the others
            self._servers.remove(server)
            return "idle"
        if not answers:
            errors = [text for reply in replies if reply.error is not None
                      for text in [_error_text(reply.error)] if text]
            if errors and errors[0].startswith("busy"):  # overloaded: back off, then again
                log.warning("the coordinator of %s is busy", experiment)
                return "lost"
            if errors:  # the coordinator's error: an older or newer protocol, for one
                log.error("the coordinator of %s answered with an error: %s", experiment,
                          errors[0])
                self.refusal = errors[0]
                return "refused"
            log.warning("no answer from the coordinator of %s", experiment)
            return "lost"
        try:
            body = protocol.unpack(answers[0], experiment)
        except ProtocolError as error:
            log.error("bad answer from the coordinator of %s: %s", experiment, error)
            return "lost"
        if body["type"] == "refused":
            reason = str(body.get("reason", "?"))[:500]
            log.error("the coordinator of %s refused this worker: %s", experiment, reason)
            self.refusal = reason
            return "refused"
        if body["type"] == "batch":
            self._do_batch(experiment, body, server)
            return "batch"
        if body["type"] == "stop" and server is None:
            log.info("coordinator of %s has no more work", experiment)
            return "stop"
        self._current += 1  # nothing here now: ask the next one
        return "idle"

    def _do_batch(self, experiment: str, body: dict, server: str | None = None) -> None:
        batch_id = body.get("batch_id") if isinstance(body.get("batch_id"), str) else "?"
        try:
            token = protocol.decode_assignment_token(body)
        except ProtocolError as error:
            log.error("batch %s came without a valid lease: %s", batch_id, error)
            return
        try:
            batch = protocol.decode_batch(body)
            started = time.perf_counter()
            trajectories = roll_out(batch)
            elapsed = time.perf_counter() - started
            payload = protocol.encode_result(
                experiment, self.worker_id, batch.batch_id, token, trajectories, elapsed
            )
        except Exception as error:  # report any failure to the coordinator, never drop silently
            log.error("batch %s failed: %s", batch_id, error)
            payload = protocol.encode_failure(
                experiment, self.worker_id, batch_id or "?", token,
                "".join(traceback.format_exception_only(error)).strip())
        self._send_result(experiment, batch_id, payload, server)
        self.batches_done += 1

    def _send_result(self, experiment: str, batch_id: str, payload: bytes,
                     server: str | None = None) -> None:
        """Send a result until the coordinator answers it. A result whose answer is lost (the
        query timed out) is sent again, up to ``RESULT_ATTEMPTS`` times: the coordinator
        acknowledges a repeat as a duplicate, so sending twice is harmless, while giving up
        would leave the batch to its deadline."""
        for attempt in range(1, RESULT_ATTEMPTS + 1):
            if self.stop.is_set():
                return
            busy = False
            for reply in self.edge.ask(protocol.key_result(experiment, server), payload,
                                       self.options.request_timeout_seconds):
                if reply.ok is not None:
                    return
                try:
                    reason = protocol.unpack(reply.error, experiment).get("reason", "?")
                except ProtocolError:
                    reason = None  # not the coordinator's answer: Zenoh's own (a timeout)
                if reason is not None and str(reason).startswith("busy"):
                    log.warning("the coordinator is busy; sending the result of %s again "
                                "in a moment", batch_id)
                    self.stop.wait(0.2 * attempt)
                    busy = True
                    break
                if reason is not None:
                    log.warning("coordinator rejected result of %s: %s", batch_id, reason)
                    return
            if busy:
                continue
            then = "sending it again" if attempt < RESULT_ATTEMPTS else "leaving it to its deadline"
            log.warning(
                "no answer to the result of %s (attempt %d of %d); %s",
                batch_id, attempt, RESULT_ATTEMPTS, then,
            )
