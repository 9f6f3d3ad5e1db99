"""10,000 mutated real messages against a live coordinator whose joined process serves a real
run to a real worker (tests/support/fuzzing.py, the harness of bench/fuzz.py): it stays up and
stops cleanly, its rows equal the same runs computed in this process bit for bit, and what the
messages cost in events rows and memory stays bounded.

The experiment is two stepwise runs of seed 11: a short one, which the first coordinator
computes while the messages are captured, and one too long to end during the test, which the
joined process computes while it is fuzzed. Once the messages are sent, a Ctrl-C stops both
processes (the runs need not complete to show that nothing changed; resume is tested in
tests/end_to_end)."""

from __future__ import annotations

import sqlite3
from concurrent.futures import ThreadPoolExecutor
from itertools import islice
from pathlib import Path

import msgpack
import pytest

from tests.support.fuzzing import Figures, Target
from tests.support.hostile import honest_records
from tests.support.processes import wait_for

pytestmark = [pytest.mark.integration, pytest.mark.slow]

MESSAGES = 10_000
SHORT, LONG = 300, 6000  # generations of the two runs; LONG outlasts the fuzzing
# (SHORT keeps the first coordinator busy while its joined process starts and leases LONG:
# with 20, a first coordinator whose kernels load in under a second took both runs)
EXPERIMENT = f"""
variant = "stepwise"
seed = 11
evaluation_episodes = 3
[grid]
generations = [{SHORT}, {LONG}]
"""


def rows_of(db: Path, run_id: int) -> list[tuple]:
    """tests.support.processes.generation_rows's columns, of one run."""
    with sqlite3.connect(db) as connection:
        return connection.execute(
            "select r.variant, r.seed, g.generation, g.score, g.trace_lambda, g.mean_fitness, "
            "g.best_fitness, g.mean_return, g.best_return, g.critic_f, g.critic_error "
            "from generations g join runs r on r.id = g.run_id where r.id = ? "
            "order by g.generation", (run_id,)).fetchall()


def reports_with_rows(payloads: list[bytes]) -> int:
    """How many of these run reports carry generation rows."""
    return sum(any(report.get("rows") for report in msgpack.unpackb(payload).get("runs", ()))
               for payload in payloads)


def runs(db: Path) -> list[tuple]:
    with sqlite3.connect(db) as connection:
        return connection.execute("select id, generations, status from runs order by id"
                                  ).fetchall()


def test_ten_thousand_mutated_messages_cost_little_and_change_nothing(tmp_path: Path) -> None:
    experiment = tmp_path / "experiment.toml"
    experiment.write_text(EXPERIMENT)
    figures = Figures()
    honest = honest_records("stepwise", 11, LONG, 3)  # the long run's rows, undisturbed
    target = Target(tmp_path, None, run=("--config", str(experiment)), own_group=True)
    try:
        # captured: the worker's work requests and results, the joined process's run lease
        # request and its first reports with rows (once it computes the long run)
        target.start(more=lambda spy: reports_with_rows(spy.payloads("run_report")) >= 2)
        assert wait_for(lambda: rows_of(target.db, 2), 30)
        before = len(rows_of(target.db, 2))
        target.fuzz(figures, MESSAGES)
        after = len(rows_of(target.db, 2))
        with ThreadPoolExecutor(1) as pool:  # the reference's head, while they stop
            head = pool.submit(lambda: list(islice(honest, after)))
            figures.coordinator_exit = target.interrupt()
            expected = head.result()
    finally:
        target.close()
    target.measure(figures)
    summary = (f"{figures.messages} messages in {figures.seconds} s, events {figures.events}, "
               f"captured {figures.captured}, replies {figures.replies}, "
               f"RSS {figures.rss_before_kb} -> {figures.rss_after_kb} kB "
               f"(peak {figures.rss_fuzzing_peak_kb} kB after {figures.rss_fuzzing_peak_at} "
               f"messages), long run's rows {before} -> {after}, log {figures.log_bytes} B")
    assert figures.messages == MESSAGES, summary
    assert reports_with_rows(target.captured["run_report"]) >= 2, summary
    # Up through the fuzzing (Target.fuzz raises otherwise), and the joined process computed
    # the long run all along; then a Ctrl-C stops both cleanly.
    assert after > before > 0, summary
    assert figures.coordinator_exit == 130, (target.log.read_text()[-3000:], summary)
    assert runs(target.db) == [(1, SHORT, "completed"), (2, LONG, "interrupted")], summary
    # Every row stored, of both runs, is the one an undisturbed run computes.
    stored = rows_of(target.db, 2)
    assert len(stored) >= after, summary
    assert rows_of(target.db, 1) == list(honest_records("stepwise", 11, SHORT, 3)), summary
    assert stored == expected + list(islice(honest, len(stored) - after)), summary
    # Rejections are counted, not written one by one: most messages were refused, in a few
    # dozen rows (one per kind, sender and minute, for each of the two processes).
    assert figures.rejected_counted >= MESSAGES // 2, summary
    assert figures.events_rows < 200, summary
    assert figures.log_bytes < 64 * 1024, summary
    # Memory: what the messages leave behind (measured +2 to +8 MB), and the peak while
    # fuzzed: +150 MB for a 50 MB report (held as received, as bytes and decoded), or +560 MB
    # when its big value lands in a field whose whole repr the protocol's validation puts in
    # its error text.
    assert figures.rss_after_kb - figures.rss_before_kb < 32 * 1024, summary
    assert figures.rss_fuzzing_peak_kb - figures.rss_before_kb < 768 * 1024, summary
