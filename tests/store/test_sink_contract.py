"""The sink contract (store/sink.py), one suite for both sinks: what a caller writes through the
local store (ResultsStore) or through a joined process's RemoteStore ends up the same in the
first coordinator's database.

The remote sink's ``ask`` hands each message of run rows, in this process, to the first
coordinator's accept side (leased_run_rows.LeasedRuns.accept, with every check of a lease) and
its events to the store as the first coordinator stores a member's; no Zenoh, no processes.
The rows are a real run's, computed once here.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from bfc.common import run_protocol as rp
from bfc.common.domain import rollout
from bfc.coordinator import run_checkpoints as checkpoint
from bfc.coordinator.run import Run
from bfc.coordinator.run_checkpoints import dump_final
from bfc.coordinator.run_records import RunConfig
from bfc.coordinator.service.leased_run_rows import LeasedRuns
from bfc.coordinator.service.member_trust import Members
from bfc.coordinator.service.remote_sink import RemoteStore
from bfc.coordinator.service.run_leases import RunLeases
from bfc.coordinator.service.span_checks import SpanPolicy, SpanVerifier
from bfc.coordinator.store.results_store import ResultsStore, open_database
from bfc.coordinator.store.sink import ResultsSink

EXPERIMENT = "econtract"
CONFIG = RunConfig("no_critic", 5, 0, 4, 3)
MEMBER_LABEL = "m1"


def computed_calls(run_id: int) -> list[tuple[str, tuple]]:
    """The sink calls the service loop makes for one run computed to its end, in order, with
    a checkpoint at step 2 and a flush after it and at the end ("flush")."""
    run = Run(run_id, CONFIG)
    calls: list[tuple[str, tuple]] = []
    while not run.finished:
        team = (run.step - 1, *run.logging_team()) if run.step >= 1 else None
        batch = run.next_batch()
        record = run.apply(rollout(batch.move_populations, batch.target_populations,
                                   batch.move_members, batch.target_members, batch.seeds,
                                   batch.sensing))
        if record is not None:
            calls.append(("add_generation", (run_id, record, run.generations_done)))
            if team is not None and team[0] % 2 == 0:
                calls.append(("add_logging_team", (run_id, *team)))
        if run.step == 2:
            calls.append(("add_checkpoint", (run_id, run.step, checkpoint.dump(run))))
            calls.append(("add_event", ("contract_note", "checkpoint taken", None, run_id)))
            calls.append(("flush", ()))
    calls.append(("add_evaluation", (run_id, run.evaluation)))
    calls.append(("set_status", (run_id, "completed")))
    calls.append(("add_final_state", (run_id, run.step, dump_final(run))))
    calls.append(("flush", ()))
    return calls


@pytest.fixture(scope="module")
def calls() -> list[tuple[str, tuple]]:
    return computed_calls(1)


@dataclass
class Sinks:
    """A sink under test and the first coordinator's store its writes end up in."""

    sink: Any
    store: ResultsStore
    run_id: int
    answers: list  #: for the remote sink: what ask returns next (None: no answer)


def first_store(tmp_path: Path) -> tuple[ResultsStore, int]:
    store = ResultsStore(open_database(tmp_path / "results.db"), EXPERIMENT)
    store.create_experiment("test", "0", "host")
    [run_id] = store.create_runs([(CONFIG, "published")], "0")
    return store, run_id


def remote_sink(store: ResultsStore, run_id: int) -> tuple[RemoteStore, list]:
    """A RemoteStore whose ask is the first coordinator's accept side, in this process."""
    leases = RunLeases([run_id])
    member = Members().join(MEMBER_LABEL)
    [(_, token)] = leases.lease(member.member_id, 1)
    runs = LeasedRuns(leases, store, SimpleNamespace(note=lambda *_: None,
                                                     reopen=lambda *_: None),
                      SpanPolicy(0, 0.0), SpanVerifier())
    config_text, blob = store.run_config_and_checkpoint(run_id)
    runs.leased(member, run_id, token, config_text, blob)
    answers: list = []

    def ask(payload: bytes) -> dict | None:
        if answers:
            return answers.pop(0)
        message = rp.decode_run_rows_query(payload, EXPERIMENT)
        for run_rows in message.runs:
            runs.accept(member, run_rows)
        for kind, detail, worker_id, about in message.events:
            store.add_event(kind, detail[:500], worker_id=worker_id, run_id=about)
        return {"type": "run_report_ack", "refused": []}

    source = SimpleNamespace(tokens={run_id: token}, unusable={}, secret="0" * 32,
                             member_id=member.member_id)
    return RemoteStore(ask, EXPERIMENT, member.member_id, source), answers


@pytest.fixture(params=["local", "remote"])
def sinks(request, tmp_path: Path) -> Sinks:
    store, run_id = first_store(tmp_path)
    if request.param == "local":
        return Sinks(store, store, run_id, [])
    sink, answers = remote_sink(store, run_id)
    return Sinks(sink, store, run_id, answers)


def play(sinks: Sinks, calls: list[tuple[str, tuple]]) -> None:
    """The calls on the sink; each flush of a remote sink is followed by the first
    coordinator's (its loop flushes what it accepted)."""
    for name, arguments in calls:
        getattr(sinks.sink, name)(*arguments)
        if name == "flush" and sinks.sink is not sinks.store:
            sinks.store.flush()


def stored(store: ResultsStore) -> dict[str, list]:
    """What the database holds of the run, in the columns both sinks must agree on."""
    db = store.db
    return {
        "runs": [tuple(row) for row in db.execute(
            "select status, generations_done, finished_at is not null from runs")],
        "generations": [tuple(row) for row in db.execute(
            "select * from generations order by run_id, generation")],
        "logging_teams": [tuple(row) for row in db.execute(
            "select * from logging_teams order by run_id, generation")],
        "checkpoints": [tuple(row) for row in db.execute(
            "select run_id, step, state from checkpoints")],
        "final_states": [tuple(row) for row in db.execute(
            "select run_id, step, state from final_states")],
        "evaluations": [tuple(row) for row in db.execute(
            "select run_id, episodes, mean_return, sd_return from evaluations")],
        "events": [tuple(row) for row in db.execute(
            "select kind, detail, run_id from events order by id")],
    }


@pytest.fixture(scope="module")
def expected(calls, tmp_path_factory) -> dict[str, list]:
    """The database after the calls through the local store: the reference."""
    store, run_id = first_store(tmp_path_factory.mktemp("reference"))
    play(Sinks(store, store, run_id, []), calls)
    return stored(store)


def test_both_sinks_implement_the_contract(sinks: Sinks) -> None:
    assert isinstance(sinks.sink, ResultsSink)
    for name in ResultsSink.__dict__:
        if not name.startswith("_"):
            assert callable(getattr(sinks.sink, name)), name


def test_a_run_written_through_either_sink_is_stored_the_same(sinks, calls, expected) -> None:
    play(sinks, calls)
    found = stored(sinks.store)
    assert found == expected
    assert len(found["generations"]) == CONFIG.generations
    assert found["runs"] == [("completed", CONFIG.generations, 1)]
    assert found["checkpoints"] == []  # the final state replaced it
    assert len(found["logging_teams"]) == 2 and found["events"] == [
        ("contract_note", "checkpoint taken", 1)]


def test_a_rewind_through_either_sink_leaves_what_it_would_have_without_the_undone_rows(
        sinks, calls, expected) -> None:
    """Rows written and flushed, then undone back to the start (its checkpoint too) and
    written again: the database ends as if they had been written once."""
    first_flush = calls.index(("flush", ()))
    play(sinks, calls[:first_flush + 1])
    assert sinks.store.db["generations"].count > 0
    sinks.sink.rewind(sinks.run_id, 0, None)
    play(sinks, [call for call in calls if call[0] != "add_event"])
    assert stored(sinks.store) == expected


def test_nothing_is_lost_while_a_flush_fails(sinks, calls, expected, monkeypatch) -> None:
    first_flush = calls.index(("flush", ()))
    writes = calls[:first_flush]
    play(sinks, writes)
    assert sinks.sink.pending() > 0
    if sinks.sink is sinks.store:  # the database refuses the write
        from bfc.coordinator.store.results_store import DatabaseLockedError

        def locked(*_: Any, **__: Any) -> None:
            raise DatabaseLockedError("database is locked")

        monkeypatch.setattr(sinks.store, "_write", locked)
        with pytest.raises(DatabaseLockedError):
            sinks.sink.flush()
        monkeypatch.undo()
    else:  # the first coordinator does not answer
        sinks.answers.append(None)
        sinks.sink.flush()
    assert sinks.sink.pending() > 0
    assert sinks.store.db["generations"].count == 0
    play(sinks, calls[first_flush:])
    assert sinks.sink.pending() == 0
    found = stored(sinks.store)
    # the local store also says, among the events, that its writes were paused
    found["events"] = [event for event in found["events"] if event[0] != "database_paused"]
    assert found == expected
    assert not sinks.sink.must_stop()


def test_the_runs_refused_are_named_by_refused(sinks, calls) -> None:
    assert sinks.sink.refused() == set()
    if sinks.sink is sinks.store:
        return  # the first coordinator's runs are its own
    sinks.sink.add_generation(*calls[0][1])
    sinks.answers.append({"type": "run_report_ack", "refused": [sinks.run_id]})
    sinks.sink.flush()
    assert sinks.sink.refused() == {sinks.run_id}
    sinks.sink.refused().discard(sinks.run_id)  # the loop dropped the run
    assert sinks.sink.refused() == set()


def test_a_released_run_keeps_its_state_for_whoever_continues_it(sinks, calls) -> None:
    first_flush = calls.index(("flush", ()))
    step, state = calls[first_flush - 2][1][1:]
    play(sinks, calls[:first_flush + 1])
    sinks.sink.release(sinks.run_id, step, state)
    sinks.sink.flush_waiting()
    sinks.store.flush_waiting()
    assert sinks.store.run_config_and_checkpoint(sinks.run_id)[1] == state
