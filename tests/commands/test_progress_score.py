"""The progress line's score (issue 22): a mean over the runs of one arm, and none when the
runs form several arms, where such a mean would mix variants or settings."""

from __future__ import annotations

from pathlib import Path

from bfc.coordinator.app.progress import ProgressDisplay
from bfc.coordinator.run_records import RunConfig
from bfc.coordinator.service.status import ProgressSnapshot
from bfc.coordinator.store.results_store import ResultsStore, open_database


def _store(tmp_path: Path, configs: list[RunConfig]) -> tuple[ResultsStore, list[int]]:
    store = ResultsStore(open_database(tmp_path / "r.db"), "e1")
    store.create_experiment("test", "test", "host")
    return store, store.create_runs([(config, "published") for config in configs], "test")


def test_seeds_of_one_variant_are_one_arm_and_variants_are_several(tmp_path: Path) -> None:
    store, runs = _store(tmp_path, [RunConfig("stepwise", seed, 0, 10) for seed in range(3)]
                         + [RunConfig("no_critic", 0, 0, 10)])
    assert store.arm_count(runs[:3]) == 1
    assert store.arm_count(runs) == 2


def _line(recent_score) -> str:
    display = ProgressDisplay([1, 2], 20, 0, True, "e1", "tcp/127.0.0.1:7447", Path("r.db"),
                              recent_score=recent_score)
    display.update(ProgressSnapshot(done={1: 5, 2: 5}, total={1: 10, 2: 10}, last_score={},
                                    workers=0, batches_in_flight=0, local_threads=2))
    return "\n".join(display._view.lines(200))


def test_the_line_shows_a_score_for_one_arm_only() -> None:
    assert "score 4.25 (mean of last 100 gen, over runs)" in _line(lambda: 4.25)
    several = _line(None)
    assert "score" in several and "bfc-results table" in several
    assert "mean of last" not in several
