"""Well-formed lies on the member keys of a live first coordinator while a real
``bfc-coordinator join`` works (tests/support/member_fuzzing.py, the harness of
``python -m bench.fuzz --members``, which sends 10,000 and prints the figures).

Messages under the honest process's own id and secret (captured by a spy) and under those of
members the fuzzer joins itself reach the report checks: NaN, infinite and huge values, wrong
generations and statuses, damaged checkpoints, rewinds, full and foreign event lists, stale
tokens, runs they do not hold, wrong secrets, other members' ids; an anchor member holds a run
with plausible rows of wrong values all along and is caught at the end. The honest process is
quarantined by a mutant of its own reports, its work undone, and a new one takes its place.
Through all of it the first coordinator stays up and exits 0, and every row and evaluation is
the one a single process computes with no attacker."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from bfc.coordinator.service.member_trust import ALL_EVENTS_PER_MINUTE
from tests.support.member_fuzzing import member_attack

pytestmark = [pytest.mark.integration, pytest.mark.slow]

MESSAGES = 2000  #: 6 to 12 s of sending on 2 shared cores; the whole test 20 to 50 s
RUNS, GENERATIONS = 5, 150  #: per variant (stepwise, no_critic): 1,500 rows


def test_lies_on_the_member_keys_are_refused_undone_and_bounded(tmp_path: Path) -> None:
    figures = member_attack(tmp_path, MESSAGES, RUNS, GENERATIONS, seed=1)
    log = (tmp_path / "first.log").read_text()[-3000:]
    summary = (f"{figures.messages} messages in {figures.seconds} s by key {figures.by_role}, "
               f"by speaker {figures.by_who}, replies {figures.replies}, members "
               f"{figures.members}, events {figures.events}, DB {figures.db_bytes} B "
               f"(during {figures.db_bytes_after} B), RSS {figures.rss_before_kb} -> "
               f"{figures.rss_after_kb} kB (peak {figures.rss_peak_kb} kB), joined exits "
               f"{figures.honest_exits}, statuses {figures.statuses}\n{log}")
    assert figures.messages == MESSAGES and not figures.harness_errors, summary
    # Up throughout, and ended cleanly once the runs were done: every one completed, with
    # the rows and evaluations of one process alone.
    assert figures.coordinator_exit == 0, summary
    assert figures.statuses == {"completed": 2 * RUNS}, summary
    assert figures.rows_identical and figures.evaluations_identical, summary
    # The lies reached the checks: fakes were quarantined, the anchor too, and the honest
    # process once its own reports were replayed; the one that took its place ended with
    # the experiment (exit 0), the quarantined one with 2.
    members = figures.members
    assert members["fakes_quarantined"] >= 5 and figures.anchor_quarantined, summary
    # Its replayed credentials quarantine it only if a mutant reached the checks under a
    # lease it still held (in some runs every such mutant is refused as not its lease).
    if members["honest_quarantined_at"] is not None:
        assert figures.honest_exits[0] == 2, summary
    assert figures.honest_exits[-1] == 0, summary
    # Database: the events rows are a few per member joined and leasing (run_leased,
    # member_quarantined, run_rewound: 3 per fake, 1 per run leased), the members' own events
    # (at most ALL_EVENTS_PER_MINUTE a minute, whatever the number of members: each spammer
    # is a new member), the refused messages counted (one row per kind and sender a minute,
    # at most 17) and a few of the runs' own; none per refused message.
    minutes = math.ceil((figures.seconds + figures.finish_seconds) / 60) + 1
    joined = members["fakes_joined"] + members["runs_leased_to_fakes"] + 10
    bound = 4 * joined + minutes * (ALL_EVENTS_PER_MINUTE + 17) + 100
    assert figures.events_rows <= bound, (bound, summary)
    assert figures.rejected_counted >= MESSAGES // 4, summary
    # The file at the end: 1,500 rows, the final states and evaluations, the events (a
    # member's detail is cut to 500 characters): about 1 MB measured; the runs' checkpoints
    # (1.2 MB each) are gone once they complete.
    assert figures.db_bytes < 4 * 2**20, summary
    # Memory: what the attack leaves behind (measured +6 to +10 MB), and the peak (+15 MB:
    # a few 1.2 MB checkpoints decoded at once).
    assert figures.rss_after_kb - figures.rss_before_kb < 64 * 1024, summary
    assert figures.rss_peak_kb - figures.rss_before_kb < 256 * 1024, summary
