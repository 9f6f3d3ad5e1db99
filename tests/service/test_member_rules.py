"""The pure rules of joined coordinators: what a report may say (service/run_rows_checks.py),
who a member is (service/member_trust.py), how run leases are capped and expire
(service/run_leases.py), and which spans are checked (service/span_checks.py). No Zenoh."""

from __future__ import annotations

import math

import pytest

from bfc.common import run_protocol as rp
from bfc.coordinator.run_records import RunConfig
from bfc.coordinator.service.member_trust import EVENTS_PER_MINUTE, Members
from bfc.coordinator.service.run_leases import FIRST_COORDINATOR, RunLeases
from bfc.coordinator.service.run_rows_checks import (
    LeaseView,
    RunRowsRefused,
    check_run_rows,
    score_bound,
)
from bfc.coordinator.service.span_checks import SpanPolicy, same_row

CONFIG = RunConfig("stepwise", 0, 0, 10, 3)


def row(generation: int, score: float = 2.0, **changes) -> list:
    values = [generation, score, None, 0.5, 0.5, 1.0, 3.0, None, None, 0.01]
    for name, value in changes.items():
        values[rp.ROW_FIELDS.index(name)] = value
    return values


def view(start: int = 0, next_generation: int | None = None) -> LeaseView:
    return LeaseView(CONFIG, start, start if next_generation is None else next_generation)


def report(**fields) -> rp.RunRows:
    return rp.RunRows(2, "t" * 32, **fields)


def test_the_score_bound_is_every_poi_captured_at_every_step() -> None:
    assert score_bound(CONFIG) == 100 * 4  # docs/method.md's domain: 100 steps, 4 POIs


def test_contiguous_rows_in_range_are_accepted_and_move_the_lease_on() -> None:
    assert check_run_rows(report(rows=[row(3), row(4)], generations_done=5), view(3)) == 5
    assert check_run_rows(report(), view(3)) == 3  # nothing new


@pytest.mark.parametrize("fields, reason", [
    (dict(rows=[row(4)], generations_done=5), "expected 3"),
    (dict(rows=[row(3), row(3)], generations_done=5), "expected 4"),
    (dict(rows=[row(3, math.nan)], generations_done=4), "score is nan"),
    (dict(rows=[row(3, math.inf)], generations_done=4), "score is inf"),
    (dict(rows=[row(3, 401.0)], generations_done=4), "outside [0, 400.0]"),
    (dict(rows=[row(3, 9.99)], generations_done=4), "not a whole score"),
    (dict(rows=[row(3, mean_fitness=1e308 * 10)], generations_done=4), "mean_fitness is inf"),
    (dict(rows=[row(3, trace_lambda=1.5)], generations_done=4), "trace_lambda"),
    (dict(rows=[row(3)], generations_done=10**15), "generations_done"),
    (dict(rewind=2), "outside its own span [3, 3]"),
    (dict(rewind=4), "outside its own span"),
    (dict(status="completed", rows=[row(3)], generations_done=4), "completed after 4"),
    (dict(evaluation=[3, 1.0, 0.5]), "an evaluation at generation 3"),
    (dict(checkpoint=[9, b""]), "checkpoint at step 9"),
])
def test_impossible_reports_are_refused(fields: dict, reason: str) -> None:
    with pytest.raises(RunRowsRefused, match=reason.replace("[", r"\[").replace("]", r"\]")):
        check_run_rows(report(**fields), view(3))


def test_no_row_past_the_run_and_the_evaluation_is_checked_at_its_end() -> None:
    with pytest.raises(RunRowsRefused, match="past the run"):
        check_run_rows(report(rows=[row(10)], generations_done=11), view(10))
    end = view(9)
    with pytest.raises(RunRowsRefused, match="evaluation mean nan"):
        check_run_rows(report(rows=[row(9)], generations_done=10,
                                evaluation=[3, math.nan, 0.0]), end)
    with pytest.raises(RunRowsRefused, match="3 episodes|asks for 3"):
        check_run_rows(report(rows=[row(9)], generations_done=10,
                                evaluation=[100, 1.0, 0.0]), view(9))
    assert check_run_rows(report(rows=[row(9)], generations_done=10, status="completed",
                                   evaluation=[3, 1.0, 0.5], final_state=[11, b""]),
                            view(9)) == 10


def test_a_rewind_inside_the_span_then_rows_from_there() -> None:
    assert check_run_rows(report(rewind=4, rows=[row(4)], generations_done=5),
                            view(3, 6)) == 5
    # a checkpoint taken between the report's rows (a run at step 5 has rows through 3)
    assert check_run_rows(report(rows=[row(3), row(4), row(5)], generations_done=6,
                                   checkpoint=[5, b""]), view(3)) == 6


def test_members_are_named_with_a_secret_and_never_like_the_owner() -> None:
    members = Members()
    first = members.join("host-1")
    assert first.member_id == "host-1" and len(first.secret) == rp.SECRET_LENGTH
    assert members.join("host-1").member_id.startswith("host-1-")  # taken: random suffix
    assert members.join(FIRST_COORDINATOR).member_id != FIRST_COORDINATOR
    assert members.get("host-1", first.secret) is first
    assert members.get("host-1", "0" * rp.SECRET_LENGTH) is None
    assert members.get("made-up", first.secret) is None


def test_a_token_of_no_member_changes_nothing() -> None:
    members = Members()
    assert members.token_appeared(FIRST_COORDINATOR) is None
    assert members.token_gone(FIRST_COORDINATOR) is None
    member = members.join("host-2")
    assert members.token_gone("host-2") is None  # never seen alive
    assert members.token_appeared("host-2") is member
    assert members.token_gone("host-2") is member
    assert not members.present(member)


def test_a_token_seen_before_the_join_counts_once_it_joins() -> None:
    """A process that joined an earlier first coordinator keeps its token and joins again."""
    members = Members()
    assert members.token_appeared("host-3") is None
    assert members.join("host-3").alive


def test_events_per_minute_are_bounded() -> None:
    members = Members()
    member = members.join("host-4")
    allowed = sum(member.may_add_event(30.0) for _ in range(EVENTS_PER_MINUTE + 50))
    assert allowed == EVENTS_PER_MINUTE
    assert member.may_add_event(90.0)  # the next minute


def test_leases_are_capped_per_member_and_expire_without_progress() -> None:
    now = [0.0]
    leases = RunLeases([1, 2, 3, 4], clock=lambda: now[0])
    assert [run for run, _ in leases.lease("m", 4096, cap=2)] == [1, 2]
    assert leases.lease("m", 4096, cap=2) == []
    now[0] = 50.0
    leases.progressed(1)
    now[0] = 121.0
    assert leases.stalled(120.0) == [(2, "m")]
    [(own, _)] = leases.lease(FIRST_COORDINATOR, 1)
    now[0] = 10_000.0
    assert own not in [run for run, _ in leases.stalled(120.0)]  # the owner's never expire


def test_a_run_a_member_said_failed_goes_to_the_owner_alone() -> None:
    leases = RunLeases([1, 2])
    leases.owner_only(1)
    assert [run for run, _ in leases.lease("m", 2)] == [2]
    assert [run for run, _ in leases.lease(FIRST_COORDINATOR, 2)] == [1]


def test_probation_spans_are_all_checked_then_a_fraction() -> None:
    policy = SpanPolicy(probation=2, fraction=0.5, seed=10)
    assert policy.should_check(0) and policy.should_check(1)
    assert [policy.should_check(2), policy.should_check(3)] == [False, True]  # seed 10
    assert not any(SpanPolicy(0, 0.0).should_check(n) for n in range(100))


def test_rows_are_compared_bit_for_bit_but_the_wall_clock() -> None:
    assert same_row(row(3), row(3, train_seconds=99.0))
    assert not same_row(row(3), row(3, 3.0))
    assert not same_row(row(3), row(3, critic_f=0.0))
