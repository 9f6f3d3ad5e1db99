"""10,000 mutated real messages against a live coordinator serving a real run to a real
worker and a joined process (bench/fuzz.py): it stays up, its rows equal a reference run's bit
for bit, and what the messages cost in events rows and memory stays bounded."""

from __future__ import annotations

from pathlib import Path

import pytest

from bench.fuzz import attack

pytestmark = pytest.mark.integration

MESSAGES = 10_000
GENERATIONS = 1500  # per run, two runs: long enough to be running through the fuzzing


def test_ten_thousand_mutated_messages_cost_little_and_change_nothing(tmp_path: Path) -> None:
    figures = attack(tmp_path, messages=MESSAGES, generations=GENERATIONS)
    summary = (f"{figures.messages} messages in {figures.seconds} s, events {figures.events}, "
               f"RSS {figures.rss_before_kb} -> {figures.rss_after_kb} kB "
               f"(peak {figures.rss_fuzzing_peak_kb} kB after {figures.rss_fuzzing_peak_at} "
               f"messages), run {figures.run_seconds} s")
    assert figures.messages == MESSAGES, summary
    assert figures.coordinator_exit == 0, summary
    assert figures.rows_identical, summary
    # Rejections are counted, not written one by one: most messages were refused, in a few
    # dozen rows (one per kind, sender and minute, for each of the two processes).
    assert figures.rejected_counted >= MESSAGES // 2, summary
    assert figures.events_rows < 200, summary
    assert figures.log_bytes < 64 * 1024, summary
    # Memory: what the messages leave behind (measured +2 to +8 MB), and the peak while
    # fuzzed: +150 MB for a 50 MB report (held as received, as bytes and decoded), or +560 MB
    # when its big value lands in a field whose whole repr the protocol's validation puts in
    # its error text (see test_rejections.py's xfail).
    assert figures.rss_after_kb - figures.rss_before_kb < 32 * 1024, summary
    assert figures.rss_fuzzing_peak_kb - figures.rss_before_kb < 768 * 1024, summary
