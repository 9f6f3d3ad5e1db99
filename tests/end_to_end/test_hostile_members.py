"""Hostile and faulty joined coordinators against a live first coordinator: nothing a member
sends rewrites, stalls or breaks the experiment (docs/design.md §7).

Each test is a real first coordinator process and a real Zenoh client that plays one or more
joined coordinators (tests/support/hostile_member.py). The first coordinator computes one run
at a time, so the second run waits in the queue for the peer to lease it. Every test ends with
the rows of both runs bit-identical to the same runs computed in this process with no peer at
all (tests.support.hostile.honest_rows).
"""

from __future__ import annotations

import math
import signal
import sqlite3
import subprocess
import time
from pathlib import Path

import msgpack
import pytest
from typer.testing import CliRunner

from bfc.common import run_protocol as rp
from bfc.coordinator.results.cli import app as results_app
from tests.support.hostile import Peer, honest_rows, random_token
from tests.support.hostile_member import HonestRun, Member, Refused
from tests.support.processes import (
    coordinator_command,
    count,
    environment,
    free_port,
    generation_rows,
    wait_for,
)

pytestmark = [pytest.mark.integration, pytest.mark.slow]

VARIANT, GENERATIONS, EPISODES = "stepwise", 300, 3
RUNS = ("--variant", VARIANT, "--runs", "2", "--generations", str(GENERATIONS),
        "--evaluation-episodes", str(EPISODES), "--workers", "1", "--apply-threads", "1",
        "--max-active-runs", "1", "--checkpoint-seconds", "1")


@pytest.fixture(scope="module")
def reference() -> list[tuple]:
    return honest_rows(VARIANT, (0, 1), GENERATIONS, EPISODES)


class Served:
    """A first coordinator process on a free port, and a peer connected to it."""

    def __init__(self, tmp_path: Path, *arguments: str, env: dict | None = None) -> None:
        self.db = tmp_path / "r.db"
        self.log = tmp_path / "coordinator.log"
        self.port = free_port()
        self.process = subprocess.Popen(
            coordinator_command(self.db, self.port, *RUNS, *arguments),
            stdout=open(self.log, "wb"), stderr=subprocess.STDOUT,
            env=environment() | (env or {}), stdin=subprocess.DEVNULL)
        self.peer = Peer(self.port)
        self.peer.find_experiment()

    def member(self, label: str = "hostile") -> Member:
        return Member(self.peer, label).join()

    def leased(self, member: Member) -> rp.LeasedRun:
        """The run waiting in the queue, leased by ``member``."""
        runs: list[rp.LeasedRun] = []
        assert wait_for(lambda: bool(runs.extend(member.lease(1)) or runs), 60), self.text()
        return runs[0]

    def finish(self, timeout: float = 240) -> str:
        assert self.process.wait(timeout) == 0, self.text()
        return self.text()

    def text(self) -> str:
        return self.log.read_text(errors="replace")

    def close(self) -> None:
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait()
        self.peer.close()

    def events(self, kind: str) -> int:
        return count(self.db, "select count(*) from events where kind = ?", (kind,))


@pytest.fixture
def served(tmp_path: Path, request):
    marker = request.node.get_closest_marker("env")
    served = Served(tmp_path, env=marker.args[0] if marker else None)
    yield served
    served.close()


def bad_rows(count_: int = 1, **changes) -> list[list]:
    rows = []
    for generation in range(count_):
        row = [generation, 0.0, None, 0.5, 0.5, 0.0, 0.0, None, None, 0.001]
        for name, value in changes.items():
            row[rp.ROW_FIELDS.index(name)] = value
        rows.append(row)
    return rows


def test_the_owner_token_and_made_up_members_change_nothing(served: Served, reference) -> None:
    """A token ``members/owner`` declared and withdrawn, and leases and reports under ids or
    secrets the first coordinator never gave, are refused; a member's forged rows (score 9.99)
    quarantine it, and its run is computed again."""
    peer = served.peer
    outsider = Member(peer)
    token = outsider.declare_token("owner")
    time.sleep(0.5)
    token.undeclare()
    for member_id, secret in (("owner", random_token()), ("made-up", random_token())):
        with pytest.raises(Refused, match="not a member this coordinator named"):
            outsider.lease(4096, member_id=member_id, secret=secret)
        with pytest.raises(Refused, match="not a member"):
            outsider.report([rp.RunRows(1, random_token(), rows=bad_rows(1, score=9.99),
                                          generations_done=1)],
                            member_id=member_id, secret=secret)
    liar = served.member()
    with pytest.raises(Refused, match="not a member"):  # the id is public, the secret not
        outsider.lease(1, member_id=liar.member_id, secret=random_token())
    leased = served.leased(liar)
    ack = liar.report([rp.RunRows(leased.run_id, leased.lease,
                                    rows=bad_rows(1, score=9.99), generations_done=1)])
    assert "score 9.99" in ack["quarantined"]
    served.finish()
    assert generation_rows(served.db) == reference
    assert served.events("member_quarantined") == 1
    assert served.events("row_mismatch") == 0


def test_rewinds_only_inside_a_members_own_span(served: Served, reference) -> None:
    """A rewind of a run the member does not hold is refused; a rewind past its own span
    quarantines it. No stored row of anyone else is deleted."""
    liar = served.member()
    leased = served.leased(liar)
    ack = liar.report([rp.RunRows(1, random_token(), status="released", rewind=0)])
    assert ack["refused"] == [1] and "quarantined" not in ack
    ack = liar.report([rp.RunRows(leased.run_id, leased.lease, rewind=7)])
    assert "outside its own span" in ack["quarantined"]
    served.finish()
    assert generation_rows(served.db) == reference


def test_a_damaged_checkpoint_is_refused_and_the_run_goes_on(served: Served, reference) -> None:
    """Checkpoint bytes that are damaged, or valid msgpack missing a key, handed back with
    ``released``: the member is quarantined, the run continues from the last accepted
    checkpoint, and the first coordinator stays up; a later resume has nothing to fix."""
    for blob in (b"\x93damaged" * 10, msgpack.packb({"format": 1})):
        member = served.member()
        leased = served.leased(member)
        ack = member.report([rp.RunRows(leased.run_id, leased.lease, status="released",
                                          checkpoint=[1, blob])])
        assert "checkpoint refused" in ack["quarantined"]
    served.finish()
    assert generation_rows(served.db) == reference
    resumed = subprocess.run([*coordinator_command(served.db, free_port())[:3], "resume",
                              "--db", str(served.db), "--quiet"],
                             capture_output=True, text=True, env=environment(), timeout=120)
    assert resumed.returncode == 0, resumed.stderr


IMPOSSIBLE = {
    "NaN score": dict(rows=bad_rows(1, score=math.nan), generations_done=1),
    "infinite score": dict(rows=bad_rows(1, score=math.inf), generations_done=1),
    "huge mean fitness": dict(rows=bad_rows(1, mean_fitness=1e308 * 10), generations_done=1),
    "score 1e308": dict(rows=bad_rows(1, score=1e308), generations_done=1),
    "a repeated generation": dict(rows=bad_rows(1) * 2, generations_done=2),
    "generation 10^12": dict(rows=[[10**12, *bad_rows(1)[0][1:]]], generations_done=10**12),
    "generations_done 10^15": dict(rows=bad_rows(1), generations_done=10**15),
    "completed after 5 rows": dict(rows=bad_rows(5), generations_done=5, status="completed"),
    "evaluation [3, NaN, inf]": dict(evaluation=[EPISODES, math.nan, math.inf]),
}


def test_impossible_reports_are_refused(served: Served, reference, tmp_path: Path) -> None:
    """Each impossible report quarantines the member that sent it; nothing of it is stored,
    and the results commands read the database without a traceback."""
    for number, (name, fields) in enumerate(IMPOSSIBLE.items()):
        member = served.member(f"impossible-{number}")
        leased = served.leased(member)
        try:
            ack = member.report([rp.RunRows(leased.run_id, leased.lease, **fields)])
        except Refused as error:  # refused as malformed before any lease is looked at
            assert "must be" in str(error), name
            member.report([rp.RunRows(leased.run_id, leased.lease, status="released")])
            continue
        assert ack.get("quarantined"), name
    served.finish()
    assert generation_rows(served.db) == reference
    runner = CliRunner()
    for command in (["table"], ["report", "--out", str(tmp_path / "report.html")],
                    ["curves", "--out", str(tmp_path / "curves.png")]):
        shown = runner.invoke(results_app, [*command, "--db", str(served.db)])
        assert shown.exit_code == 0 and shown.exception is None, shown.output


@pytest.mark.env({"BFC_RUN_LEASE_SECONDS": "2", "BFC_MEMBER_MAX_RUNS": "1"})
def test_a_member_that_leases_everything_and_stays_silent_loses_its_runs(
        served: Served, reference) -> None:
    """``count`` 4096 gets at most the per-member cap, and a lease without progress expires;
    the run is computed by the first coordinator, while the silent member stays alive."""
    silent = served.member()
    assert len(served.leased(silent) and silent.lease(4096)) == 0  # capped at one run
    text = served.finish()
    assert served.events("run_lease_expired") >= 1, text
    assert generation_rows(served.db) == reference


def test_a_members_events_are_its_own_and_bounded(served: Served, reference) -> None:
    """Events about other runs are refused, too many in one report refuse the report, and a
    member stores at most its per-minute share; the database stays small."""
    member = served.member()
    huge = [["run_failed", "x" * 2000, "w", None]] * 65_536
    with pytest.raises(Refused, match="at most"):
        member.report([], events=huge)
    forged = [[kind, "x" * 2000, "w", 1] for kind in
              ("run_failed", "worker_quarantined", "run_rewound")] * 80
    for _ in range(4):
        member.report([], events=forged)
        member.report([], events=[["note", "x" * 2000, None, None]] * 256)
    served.finish()
    assert generation_rows(served.db) == reference
    stored = count(served.db, "select count(*) from events where kind = 'note'")
    # member_trust.EVENTS_PER_MINUTE; the reports, sent within seconds, span at most 2 minutes
    assert 120 <= stored <= 240, stored
    assert count(served.db, "select count(*) from events where kind in ('run_failed', "
                 "'worker_quarantined', 'run_rewound')") == 0
    assert served.db.stat().st_size < 8 * 2**20


def lie(row: list) -> list:
    """A plausible lie: one more capture in the logged episode (a whole score in range)."""
    row[1] = row[1] + 1.0
    return row


SPAN = 20  #: generations between the liar's checkpoints
#: a post-probation span draw (random.Random(seed).random()) that is not checked, then one
#: that is: the liar's first lie goes unchecked, its second is caught
CHECK_SEED, CHECK_FRACTION = "10", "0.5"


@pytest.mark.env({"BFC_MEMBER_CHECK_FRACTION": CHECK_FRACTION,
                  "BFC_MEMBER_CHECK_SEED": CHECK_SEED})
def test_a_member_honest_through_probation_then_lying_is_caught(served: Served,
                                                                  reference) -> None:
    """Two honest spans (probation), then lies: the first goes unchecked, the second is
    computed again and differs. The member is quarantined, the run it held is rewound to
    its lease's start, and every row ends as the honest run's."""
    liar = served.member()
    run = HonestRun(served.leased(liar))
    acks = [liar.report([run.span(SPAN)]) for _ in range(2)]
    assert not any(ack.get("quarantined") for ack in acks)
    caught = None
    for _ in range(10):
        ack = liar.report([run.span(SPAN, lie)])
        if ack.get("quarantined"):
            caught = ack["quarantined"]
            break
        time.sleep(1.0)  # the check runs on the first coordinator's thread meanwhile
    assert caught and "do not verify" in caught, caught
    text = served.finish()
    assert generation_rows(served.db) == reference, text
    assert served.events("member_quarantined") == 1


@pytest.mark.env({"BFC_MEMBER_PROBATION_SPANS": "0", "BFC_MEMBER_CHECK_FRACTION": "0"})
def test_without_verification_the_lies_are_kept(served: Served, reference) -> None:
    """The control of the test above: with verification off, the same liar's rows are
    stored. So it is verification that catches it."""
    liar = served.member()
    run = HonestRun(served.leased(liar))
    for number in range(GENERATIONS // SPAN + 1):
        ack = liar.report([run.span(SPAN, lie if number >= 2 else None)])
        assert not ack.get("quarantined")
    served.finish()
    assert generation_rows(served.db) != reference
    forged = sqlite3.connect(served.db).execute(
        "select count(*) from generations where run_id = 2").fetchone()[0]
    assert forged == GENERATIONS


def test_a_damaged_stored_checkpoint_restarts_its_run_from_generation_0(
        tmp_path: Path, reference) -> None:
    """A checkpoint damaged in the database (by an earlier version, or a disk): ``resume``
    says so in one line, computes that run again from generation 0, and ends with the
    honest rows."""
    served = Served(tmp_path)
    try:
        assert wait_for(lambda: count(served.db, "select count(*) from checkpoints") > 0
                        and count(served.db, "select count(*) from generations") > 20, 120)
        served.process.send_signal(signal.SIGINT)
        assert served.process.wait(60) == 130, served.text()
    finally:
        served.close()
    with sqlite3.connect(served.db) as connection:
        connection.execute("update checkpoints set state = ?", [msgpack.packb({"format": 1})])
    resumed = subprocess.run([*coordinator_command(served.db, free_port())[:3], "resume",
                              "--db", str(served.db), "--quiet"],
                             capture_output=True, text=True, env=environment(), timeout=240)
    assert resumed.returncode == 0, resumed.stderr
    assert "starts again from generation 0" in resumed.stderr
    assert "Traceback" not in resumed.stderr
    assert generation_rows(served.db) == reference


def test_a_fake_first_coordinator_cannot_stop_a_join(tmp_path: Path, reference) -> None:
    """A peer answers the join and run-lease keys itself, with a damaged run: the joined
    process hears only the first coordinator, leases real runs and exits 0 with the
    experiment finished."""
    served = Served(tmp_path)
    peer = served.peer
    experiment = peer.experiment
    damaged = rp.encode_lease(experiment, [rp.LeasedRun(2, random_token(), "{}", b"\x93x")],
                              False)
    fake_secret = "0" * rp.SECRET_LENGTH

    def answer(query) -> None:
        if str(query.key_expr).endswith("/join"):
            query.reply(query.key_expr, rp.encode_joined(experiment, "fake", fake_secret))
        else:
            query.reply(query.key_expr, damaged)
        query.drop()

    queryables = [peer.session.declare_queryable(rp.key_run_join(experiment), answer),
                  peer.session.declare_queryable(rp.key_run_lease(experiment), answer)]
    log = tmp_path / "join.log"
    joined = subprocess.Popen(
        [*coordinator_command(served.db, served.port)[:3], "join", "--connect",
         f"tcp/127.0.0.1:{served.port}", "--workers", "1", "--apply-threads", "1",
         "--max-active-runs", "1", "--checkpoint-seconds", "1"],
        stdout=open(log, "wb"), stderr=subprocess.STDOUT, env=environment(),
        stdin=subprocess.DEVNULL)
    try:
        served.finish()
        assert joined.wait(60) == 0, log.read_text()
    finally:
        for queryable in queryables:
            queryable.undeclare()
        if joined.poll() is None:
            joined.kill()
        served.close()
    assert generation_rows(served.db) == reference
    assert count(served.db, "select count(*) from events where kind = 'run_leased' and "
                 "worker_id != 'fake'") >= 1, log.read_text()
