"""A joined process's sink: the rows its runs produce, sent to the first coordinator
(docs/design.md §6.2).

:class:`RemoteStore` implements the sink contract (store/sink.py) over messages of run rows:
it buffers rows, logging teams, evaluations, checkpoints, statuses and events per run, and
each flush sends them as one ``run_report`` through ``ask``, a callable that delivers the
message to the first coordinator and returns its decoded reply (None when none came, and
:class:`NotNamedError` when the first coordinator does not know this process). In a joined
process ``ask`` is a Zenoh query (member.py); in tests it may call the first coordinator's
accept side directly, so this module imports no Zenoh.

The first coordinator writes the rows, or refuses the runs whose lease this process no longer
holds (it was thought lost, and the run was leased again): :meth:`RemoteStore.refused` names
them, and the loop drops them. A reply that says ``quarantined`` stops the process. While no
reply comes nothing is lost: the rows stay buffered and every flush tries again.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

from bfc.common import run_protocol as rp
from bfc.common.errors import NotNamedError
from bfc.coordinator.run_records import EvaluationRecord, GenerationRecord

log = logging.getLogger("bfc.coordinator")



class RemoteStore:
    """The sink contract (store/sink.py) over messages of run rows sent through ``ask``."""

    def __init__(self, ask: Callable[[bytes], dict | None], experiment: str, member_id: str,
                 source: Any) -> None:
        self.ask = ask
        self.experiment = experiment
        self.member_id = member_id
        #: the MemberSource (member.py): lease tokens, runs it could not restore, the secret
        self.source = source
        self._run_rows: dict[int, rp.RunRows] = {}
        self._events: list[list[Any]] = []
        self._refused: set[int] = set()  #: runs the first coordinator refused; drop them
        self._finished_runs: set[int] = set()  #: runs whose completion was reported
        self._generations = 0
        self._started = time.monotonic()
        self._last_warning = 0.0
        #: why the first coordinator refuses this process, once it does
        self.quarantined: str | None = None
        self.on_quarantined = None  #: called (no arguments) when that happens

    def _run_rows_of(self, run_id: int) -> rp.RunRows:
        run_rows = self._run_rows.get(run_id)
        if run_rows is None:
            run_rows = rp.RunRows(run_id, self.source.tokens.get(run_id, "-"))
            self._run_rows[run_id] = run_rows
        return run_rows

    def add_generation(self, run_id: int, record: GenerationRecord,
                       generations_done: int) -> None:
        run_rows = self._run_rows_of(run_id)
        run_rows.rows.append(rp.row_of(record))
        run_rows.generations_done = generations_done
        self._generations += 1

    def set_status(self, run_id: int, status: str) -> None:
        self._run_rows_of(run_id).status = status

    def add_evaluation(self, run_id: int, record: EvaluationRecord) -> None:
        self._run_rows_of(run_id).evaluation = [record.episodes, record.mean_return,
                                                record.sd_return]

    def add_checkpoint(self, run_id: int, step: int, state: bytes) -> None:
        self._run_rows_of(run_id).checkpoint = [step, state]

    def add_logging_team(self, run_id: int, generation: int, move: Any, target: Any,
                         seed: int) -> None:
        self._run_rows_of(run_id).logging_teams.append(
            [generation, str(seed), move.tobytes(), target.tobytes()])

    def add_final_state(self, run_id: int, step: int, state: bytes) -> None:
        self._run_rows_of(run_id).final_state = [step, state]

    def add_event(self, kind: str, detail: str = "", worker_id: str | None = None,
                  run_id: int | None = None) -> None:
        self._events.append([kind, detail, worker_id or self.member_id, run_id])

    def rewind(self, run_id: int, generation: int,
               checkpoint: tuple[int, bytes] | None) -> None:
        """ResultsStore.rewind over the run rows: the rows buffered from ``generation`` on are
        dropped, and the first coordinator deletes the stored ones. A finished run (its rows
        all sent) goes back as ``released`` from generation 0, to be computed again."""
        run_rows = self._run_rows_of(run_id)
        run_rows.rows = [row for row in run_rows.rows if row[0] < generation]
        run_rows.logging_teams = [team for team in run_rows.logging_teams if team[0] < generation]
        run_rows.evaluation = run_rows.final_state = None
        run_rows.checkpoint = None if checkpoint is None else list(checkpoint)
        earlier = run_rows.rewind
        run_rows.rewind = generation if earlier is None else min(earlier, generation)
        if run_rows.status in ("completed", "failed") or run_id in self._finished_runs:
            run_rows.status, run_rows.rewind = "released", 0
        else:
            run_rows.status = "running"

    def release(self, run_id: int, step: int, state: bytes) -> None:
        """Hand the run back with its state now, so another process continues it."""
        run_rows = self._run_rows_of(run_id)
        run_rows.checkpoint = [step, state]
        run_rows.status = "released"

    def pending(self) -> int:
        return sum(len(run_rows.rows) for run_rows in self._run_rows.values()) + len(self._events)

    def must_stop(self) -> bool:
        """False: the rows wait in memory for the first coordinator without a bound (a
        quarantine stops the process instead, through ``on_quarantined``)."""
        return False

    def refused(self) -> set[int]:
        """The runs the first coordinator refused; the loop discards each id it dropped."""
        return self._refused

    def flush_waiting(self, wait_seconds: float | None = None) -> None:
        """One flush: its ask waits for the reply already (``wait_seconds`` is not used)."""
        self.flush()

    def flush(self) -> None:
        """Send everything buffered as one message of run rows; keep it if no answer came."""
        for run_id, lease in self.source.unusable.items():
            self._run_rows[run_id] = rp.RunRows(run_id, lease, status="released")
        self.source.unusable.clear()
        if not self._run_rows and not self._events:
            return
        rate = self._generations / max(1e-9, time.monotonic() - self._started)
        payload = rp.encode_run_rows(self.experiment, self.member_id, rate,
                                   list(self._run_rows.values()),
                                   self._events[:rp.MAX_EVENTS_PER_RUN_ROWS],
                                   secret=self.source.secret)
        try:
            body = self.ask(payload)
        except NotNamedError:
            self.source.join_again()
            self.member_id = self.source.member_id
            return
        if body is None or body.get("type") != "run_report_ack":
            now = time.monotonic()
            if now - self._last_warning >= 30.0:
                self._last_warning = now
                log.warning("the first coordinator cannot be reached; keeping %d row(s) and "
                            "trying again every flush", self.pending())
            return
        if self._last_warning:
            log.info("the first coordinator took the rows kept while it was away")
            self._last_warning = 0.0
        self._answered(body)

    def _answered(self, body: dict) -> None:
        """The first coordinator took the message: its quarantine and refusals count, and
        the buffer is sent."""
        quarantined = body.get("quarantined")
        if isinstance(quarantined, str) and self.quarantined is None:
            self.quarantined = quarantined[:500]
            log.error("the first coordinator refuses this process from now on: %s",
                      self.quarantined)
            if self.on_quarantined is not None:
                self.on_quarantined()
        refused = body.get("refused")
        if isinstance(refused, list):
            self._refused.update(run_id for run_id in refused if isinstance(run_id, int))
        self._finished_runs.update(run_id for run_id, run_rows in self._run_rows.items()
                                   if run_rows.status == "completed")
        self._run_rows.clear()
        del self._events[:rp.MAX_EVENTS_PER_RUN_ROWS]
