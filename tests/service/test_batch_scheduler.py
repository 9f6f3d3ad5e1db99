"""The batch scheduler: unit cases and a model-based (stateful) test."""

from __future__ import annotations

from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, invariant, precondition, rule

from bfc.coordinator.service.scheduler import Outcome, Scheduler
from tests.support.examples import examples


def leased(scheduler: Scheduler, worker: str, now: float) -> tuple[str, object] | None:
    """(batch id, payload) of a lease, as the tests below compare them."""
    got = scheduler.assign(worker, now)
    return None if got is None else (got[0].batch_id, got[1])


def test_lease_complete_and_duplicate() -> None:
    scheduler = Scheduler(deadline_seconds=5)
    scheduler.submit("a", "payload-a")
    assert leased(scheduler, "w1", now=0) == ("a", "payload-a")
    assert scheduler.assign("w2", now=0) is None
    assert scheduler.complete("a") is Outcome.ACCEPTED
    assert scheduler.complete("a") is Outcome.DUPLICATE
    assert scheduler.outstanding() == 0


def test_lost_worker_batches_go_back_to_the_front() -> None:
    scheduler = Scheduler(deadline_seconds=5)
    for batch_id in ("a", "b", "c"):
        scheduler.submit(batch_id, batch_id)
    scheduler.assign("w1", now=0)  # a
    scheduler.assign("w2", now=0)  # b
    assert scheduler.worker_lost("w1") == ["a"]
    assert leased(scheduler, "w3", now=1) == ("a", "a")  # before c
    assert leased(scheduler, "w3", now=1) == ("c", "c")


def test_overdue_batches_are_handed_out_again_and_late_results_still_count_once() -> None:
    scheduler = Scheduler(deadline_seconds=5)
    scheduler.submit("a", "a")
    scheduler.assign("slow", now=0)
    assert scheduler.expire(now=4.9) == []
    assert scheduler.expire(now=5.0) == ["a"]
    scheduler.assign("fast", now=5)
    assert scheduler.complete("a") is Outcome.ACCEPTED  # fast's result
    assert scheduler.complete("a") is Outcome.DUPLICATE  # slow's late result is ignored


def test_result_for_a_requeued_unleased_batch_is_accepted_once() -> None:
    scheduler = Scheduler(deadline_seconds=5)
    scheduler.submit("a", "a")
    scheduler.assign("w1", now=0)
    scheduler.worker_lost("w1")  # token lost, but its result still arrives
    assert scheduler.complete("a") is Outcome.NOT_ASSIGNED
    assert scheduler.assign("w2", now=1) is None


def test_only_the_holder_with_its_token_holds_a_lease() -> None:
    scheduler = Scheduler(deadline_seconds=5)
    scheduler.submit("a", "a")
    lease, _ = scheduler.assign("w1", now=0)
    assert len(lease.token) == 32 and scheduler.holds("a", "w1", lease.token)
    assert not scheduler.holds("a", "w2", lease.token)  # another worker with the token
    assert not scheduler.holds("a", "w1", "0" * 32)  # the holder with a guessed token
    assert not scheduler.holds("b", "w1", lease.token)  # another batch
    scheduler.expire(now=5)
    again, _ = scheduler.assign("w1", now=5)
    assert again.token != lease.token and not scheduler.holds("a", "w1", lease.token)


def test_a_skipped_batch_waits_for_another_worker() -> None:
    scheduler = Scheduler(deadline_seconds=5)
    for batch_id in ("a", "b"):
        scheduler.submit(batch_id, batch_id)
    assert leased_skipping(scheduler, "w1", {"a"}) == "b"
    assert leased_skipping(scheduler, "w1", {"a"}) is None
    assert leased_skipping(scheduler, "w2", set()) == "a"


def leased_skipping(scheduler: Scheduler, worker: str, skipped: set[str]) -> str | None:
    got = scheduler.assign(worker, 0, lambda batch_id: batch_id in skipped)
    return None if got is None else got[0].batch_id


class SchedulerMachine(RuleBasedStateMachine):
    """Against a model: every submitted batch is completed exactly once, whatever the order
    of leases, losses, expiries and (duplicate) results."""

    def __init__(self) -> None:
        super().__init__()
        self.scheduler = Scheduler(deadline_seconds=3)
        self.now = 0.0
        self.submitted: set[str] = set()
        self.completed: set[str] = set()
        self.handed_out: set[str] = set()
        self.next_id = 0

    @rule()
    def submit(self) -> None:
        batch_id = f"b{self.next_id}"
        self.next_id += 1
        self.scheduler.submit(batch_id, batch_id)
        self.submitted.add(batch_id)

    @rule(worker=st.sampled_from(["w1", "w2", "w3"]))
    def lease(self, worker: str) -> None:
        got = leased(self.scheduler, worker, self.now)
        if got is None:
            assert self.scheduler.queued() == 0
        else:
            assert got[0] in self.submitted - self.completed
            self.handed_out.add(got[0])

    @precondition(lambda self: self.handed_out)
    @rule(data=st.data())
    def result(self, data: st.DataObject) -> None:
        batch_id = data.draw(st.sampled_from(sorted(self.handed_out)))
        outcome = self.scheduler.complete(batch_id)
        if batch_id in self.completed:
            assert outcome is Outcome.DUPLICATE
        else:
            assert outcome in (Outcome.ACCEPTED, Outcome.NOT_ASSIGNED)
            self.completed.add(batch_id)

    @rule(worker=st.sampled_from(["w1", "w2", "w3"]))
    def lose(self, worker: str) -> None:
        self.scheduler.worker_lost(worker)

    @rule(seconds=st.floats(0, 4))
    def tick(self, seconds: float) -> None:
        self.now += seconds
        self.scheduler.expire(self.now)

    @invariant()
    def books_balance(self) -> None:
        assert self.scheduler.outstanding() == len(self.submitted - self.completed)
        assert self.scheduler.queued() <= self.scheduler.outstanding()
        for worker in ("w1", "w2", "w3"):
            for batch_id in self.scheduler.assignments_of(worker):
                assert batch_id not in self.completed


TestSchedulerMachine = SchedulerMachine.TestCase
TestSchedulerMachine.settings = examples(150, stateful_step_count=40)
