"""A Zenoh client that plays a joined coordinator, hostile or faulty, against a live first
coordinator (tests only).

It speaks common/run_protocol.py over a real Zenoh session (tests.support.hostile.Peer's), so
each test in tests/end_to_end/test_hostile_members.py is what a process that reaches the first
coordinator could do. :class:`HonestRun` computes a leased run in this process exactly as a
real joined coordinator would, so a test can send honest spans, then lies.
"""

from __future__ import annotations

from typing import Any

from bfc.common import protocol
from bfc.common import run_protocol as rp
from bfc.common.domain import rollout
from bfc.coordinator import run_checkpoints as checkpoint
from bfc.coordinator.run import Run
from bfc.coordinator.run_checkpoints import dump_final, restore_run
from tests.support.hostile import Peer


class Refused(Exception):
    """The first coordinator answered with an error; the message is its reason."""


class Member:
    """One joined-coordinator identity of a peer: join, token, leases, reports."""

    def __init__(self, peer: Peer, label: str = "hostile") -> None:
        self.peer = peer
        self.label = label
        self.member_id = ""
        self.secret = ""
        self.tokens: list[Any] = []

    def ask(self, key: str, payload: bytes, timeout: float = 10.0) -> dict:
        """The first coordinator's reply body; Refused on an error reply or none."""
        for reply in self.peer.session.get(key, payload=payload, timeout=timeout):
            if reply.ok is not None:
                return protocol.unpack(reply.ok.payload.to_bytes(), self.peer.experiment)
            text = reply.err.payload.to_bytes() if reply.err is not None else b""
            try:
                reason = protocol.unpack(text, None).get("reason", "")
            except Exception:
                reason = text[:200].decode(errors="replace")
            raise Refused(str(reason))
        raise Refused("no answer")

    def join(self, declare: bool = True) -> Member:
        body = self.ask(rp.key_run_join(self.peer.experiment),
                        rp.encode_join(self.peer.experiment, self.label))
        self.member_id, self.secret = rp.decode_joined(body)
        if declare:
            self.declare_token(self.member_id)
        return self

    def declare_token(self, member_id: str):
        token = self.peer.session.liveliness().declare_token(
            rp.key_member(self.peer.experiment, member_id))
        self.tokens.append(token)
        return token

    def lease(self, count: int = 1, member_id: str | None = None,
              secret: str | None = None) -> list[rp.LeasedRun]:
        body = self.ask(rp.key_run_lease(self.peer.experiment), rp.encode_lease_request(
            self.peer.experiment, member_id or self.member_id, secret or self.secret, count))
        return rp.decode_lease(body)[0]

    def report(self, runs: list[rp.RunRows], events: list | None = None,
               member_id: str | None = None, secret: str | None = None) -> dict:
        """The ack: {refused: [...], quarantined: reason (if so)}."""
        return self.ask(rp.key_run_rows(self.peer.experiment), rp.encode_run_rows(
            self.peer.experiment, member_id or self.member_id, 1.0, runs, events or [],
            secret=secret or self.secret))

    def leave(self) -> None:
        for token in self.tokens:
            token.undeclare()
        self.tokens.clear()


class HonestRun:
    """A leased run computed here, as a joined coordinator computes it."""

    def __init__(self, leased: rp.LeasedRun) -> None:
        self.leased = leased
        self.run: Run = restore_run(leased.run_id, leased.config, leased.state)

    def rows(self, generations: int) -> list[list]:
        """The next ``generations`` rows (fewer if the run ends)."""
        rows: list[list] = []
        run = self.run
        while len(rows) < generations and not run.finished:
            batch = run.next_batch()
            record = run.apply(rollout(batch.move_populations, batch.target_populations,
                                       batch.move_members, batch.target_members, batch.seeds,
                                       batch.sensing, domain=batch.domain))
            if record is not None:
                rows.append(rp.row_of(record))
        return rows

    def span(self, generations: int, lie=None) -> rp.RunRows:
        """A report of the next ``generations`` rows and a checkpoint after them (or, at
        the run's end, its final state, evaluation and ``completed``). ``lie(row)`` may
        change each row as it is sent; the run itself goes on as computed."""
        rows = self.rows(generations)
        run = self.run
        sent = [lie(list(row)) if lie else row for row in rows]
        report = rp.RunRows(run.run_id, self.leased.lease, rows=sent,
                              generations_done=run.generations_done)
        if run.finished:
            evaluation = run.evaluation
            report.status = "completed"
            report.final_state = [run.step, dump_final(run)]
            if evaluation is not None:
                report.evaluation = [evaluation.episodes, evaluation.mean_return,
                                     evaluation.sd_return]
        else:
            report.checkpoint = [run.step, checkpoint.dump(run)]
        return report
