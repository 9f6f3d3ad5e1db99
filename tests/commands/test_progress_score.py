"""The progress line's score (issue 22): a mean over the runs of one arm, and none when the
runs form several arms, where such a mean would mix variants or settings; and the summary at
the end, per run and per arm, named by the arm, with the next command (issues 21 and 22)."""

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


def _finished(store: ResultsStore, runs: list[int], scores: list[float | None]) -> None:
    """Each run given 5 generations of a constant score (None: none) and completed; a run
    with no score is failed."""
    from bfc.coordinator.run_records import GenerationRecord

    for run_id, score in zip(runs, scores, strict=True):
        if score is not None:
            for generation in range(5):
                store.add_generation(run_id, GenerationRecord(
                    generation, score, None, 0.0, 0.0, 0.0, 0.0, None, None, 0.0),
                    generation + 1)
        store.set_status(run_id, "completed" if score is not None else "failed")
    store.flush()


def test_the_summary_gives_each_arm_its_runs_its_interval_and_the_next_command(
        tmp_path: Path) -> None:
    from bfc.common.parameters import DomainParameters, Parameters
    from bfc.coordinator.app.progress import summary_lines

    three = Parameters(domain=DomainParameters(coupling=3))
    store, runs = _store(tmp_path, [RunConfig("stepwise", seed, 0, 5) for seed in range(3)]
                         + [RunConfig("stepwise", 0, 0, 5, parameters=three),
                            RunConfig("no_critic", 0, 0, 5), RunConfig("no_critic", 1, 0, 5)])
    _finished(store, runs, [1.0, 2.0, 6.0, 4.0, 0.5, None])
    db = tmp_path / "r.db"
    # stepwise coupling=2: 1, 2, 6: mean 3, SD sqrt(7), t(0.975, 2) = 4.30265 x sqrt(7/3)
    assert summary_lines(db, runs, 200) == [
        "per run: status generations/planned: converged score (mean of the last 250)",
        "run 1: stepwise coupling=2 seed 0, completed 5/5: 1.000",
        "run 2: stepwise coupling=2 seed 1, completed 5/5: 2.000",
        "run 3: stepwise coupling=2 seed 2, completed 5/5: 6.000",
        "run 4: stepwise coupling=3 seed 0, completed 5/5: 4.000",
        "run 5: no_critic coupling=2 seed 0, completed 5/5: 0.500",
        "run 6: no_critic coupling=2 seed 1, failed 0/5: n/a",
        "per arm: runs completed, mean converged score ± 95 % t interval over runs",
        "  stepwise coupling=2: 3/3 completed, 3.00 ± 6.57",
        "  stepwise coupling=3: 1/1 completed, 4.00 (1 run: no interval)",
        "  no_critic coupling=2: 1/2 completed, 0.50 (1 run: no interval)",
        f"next: bfc-results table --db {db}",
    ]
    # the sweep's own runs decide what differs: one coupling, the variant alone
    assert summary_lines(db, runs[:3], 200)[1] == (
        "run 1: stepwise seed 0, completed 5/5: 1.000")
    # narrow: broken at spaces only, every word whole, the command on its own line
    narrow = summary_lines(db, runs, 30)
    assert " ".join(narrow).split() == " ".join(summary_lines(db, runs, 200)).split()
    assert all(len(line) <= 30 for line in narrow[:-1]) and narrow[-2] == "next:"
    assert narrow[-1] == f"bfc-results table --db {db}"
    first = narrow.index("run 1: stepwise coupling=2")
    assert narrow[first + 1] == "    seed 0, completed 5/5:"
    assert "      completed, 0.50 (1 run:" in narrow  # an arm's line, indented under it
