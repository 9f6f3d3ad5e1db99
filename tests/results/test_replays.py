"""Replays: the drawing stepper is the rollout kernel, and a stored logging team replays to the
generation's stored score (in-process and through a real coordinator's database: that of
``bfc-coordinator start``, read by ``bfc-results replay``, both run in this process by typer's
CliRunner). Which episode is shown by default (issue 22): the best logged of the last 5 stored,
on a real database of a real run's rows and logging teams (:func:`write_database`)."""

from __future__ import annotations

import functools
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from bfc.common.domain import SENSING_MODES, rollout
from bfc.coordinator.results import replay, replay_draw
from bfc.coordinator.results.cli import app as results_app
from bfc.coordinator.results.episode import step_episode
from bfc.coordinator.run import Run
from bfc.coordinator.run_records import GenerationRecord, RunConfig
from bfc.coordinator.store.reads import ResultsReader as report_queries
from bfc.coordinator.store.reads import open_read_only
from bfc.coordinator.store.results_store import ResultsStore, open_database
from tests.support.processes import start_in_process


def _random_team(rng: np.random.Generator, sharp: bool):
    concentration = 0.2 if sharp else 1.0
    move = rng.dirichlet([concentration] * 5, size=(4, 80)).astype(np.float32)
    target = rng.dirichlet([concentration] * 4, size=(4, 80)).astype(np.float32)
    return move, target


@pytest.mark.parametrize("sensing", ["published", "corrected"])
def test_the_stepper_is_the_kernel_bit_for_bit(sensing: str) -> None:
    rng = np.random.default_rng(16)
    for episode_index in range(12):
        move, target = _random_team(rng, sharp=episode_index % 2 == 0)
        seed = int(rng.integers(0, 2**63))
        fast = rollout(move[:, None], target[:, None], np.zeros((1, 4), np.int64),
                       np.zeros((1, 4), np.int64), np.array([seed], np.uint64),
                       SENSING_MODES[sensing])
        slow = replay.team_episode(move, target, seed, sensing)
        assert np.array_equal(np.array(slow.obs).T, fast.obs[0])
        assert np.array_equal(np.array(slow.moves).T, fast.moves[0])
        assert np.array_equal(np.array(slow.chosen).T, fast.targets[0])
        assert np.array_equal(np.array(slow.rewards), fast.rewards[0])
        assert len(slow.rovers) == 101 and len(slow.captures) == 100
        for t, captured in enumerate(slow.captures):  # a capture needs two rovers on the POI
            for _, cell in captured:
                assert sum(rover == cell for rover in slow.rovers[t + 1]) >= 2


def test_logging_team_replays_to_every_logged_score_in_process() -> None:
    run = Run(1, RunConfig("bidi_ens_td_lambda", seed=3, sensing=0, generations=6,
                           evaluation_episodes=2))
    scores = []
    while not run.finished:
        batch = run.next_batch()
        team = run.logging_team() if run.step >= 1 else None
        record = run.apply(rollout(batch.move_populations, batch.target_populations,
                                   batch.move_members, batch.target_members, batch.seeds,
                                   batch.sensing))
        if team is not None:
            episode = replay.team_episode(*team, "published")
            assert record is not None and episode.score == record.score
            scores.append(record.score)
    assert len(scores) == 6


@pytest.mark.integration  # the coordinator's Zenoh session, and git for its code version
@pytest.mark.slow
def test_a_coordinator_database_replays_its_stored_generations(tmp_path: Path) -> None:
    db = tmp_path / "results.db"
    code, stderr = start_in_process(db, "--variant", "stepwise", "--generations", "30",
                                    "--workers", "1", "--evaluation-episodes", "5")
    assert code == 0, stderr
    reader = open_read_only(db)
    [run_id] = [row["run_id"] for row in reader.run_summaries()]
    assert report_queries.replay_generations(reader, run_id) == [0, 29]  # K = 100 and the last
    for generation in (0, 29):
        shown = replay.replay_generation(reader, run_id, generation)
        assert shown.episode.score == shown.stored_score
    # 2 logging teams of 11,520 B of policies and their seeds, and the final state: 23,040 B
    # of final alphas with its config and evaluation (store/final_state.py)
    size = report_queries.replay_bytes(reader)[run_id]
    assert 2 * 11_520 + 23_040 <= size < 2 * 11_600 + 23_040 + 1_000
    final = replay.replay_final(reader, run_id, sample_seed=4)
    assert final.episode.score == replay.replay_final(reader, run_id, 4).episode.score
    with pytest.raises(replay.ReplayError, match="nearest 29"):
        replay.replay_generation(reader, run_id, 20)
    reader.close()
    command = ["replay", str(run_id), "--db", str(db)]
    for suffix in ("gif", "png", "svg", "json"):
        out = tmp_path / f"episode.{suffix}"
        written = CliRunner().invoke(results_app, [*command, "--out", str(out)])
        assert written.exit_code == 0, written.output
        assert out.stat().st_size > 1000
    assert (tmp_path / "episode.gif").read_bytes()[:6] == b"GIF89a"
    final_out = tmp_path / "final.svg"
    written = CliRunner().invoke(results_app, [*command, "--final", "--sample-seed", "2",
                                               "--out", str(final_out)])
    assert written.exit_code == 0, written.output
    assert "sample seed 2" in final_out.read_text()


def test_frames_are_drawn(tmp_path: Path) -> None:
    move, target = _random_team(np.random.default_rng(1), sharp=True)
    episode = step_episode(move.tolist(), target.tolist(), 7, "corrected")
    image = replay_draw.draw_frame(episode, 50, "title")
    assert image.size == (replay_draw.SIZE,
                          replay_draw.SIZE + replay_draw.HEADER + replay_draw.FOOTER)
    assert "<svg" in replay_draw.svg_text(episode) and "polyline" in replay_draw.svg_text(episode)
    # titles too long for the frame are drawn smaller, then cut at a word (and end)
    for title in ("run 1 (bidi_ens_td_lambda, seed 0), generation 5900, the best of the last 5 "
                  "stored (the latest of 2 tied)", "x" * 200, "a " * 100):
        assert replay_draw.draw_frame(episode, 0, title).size == image.size


def test_frames_say_what_happens_and_when() -> None:
    """Issue 22: G only on the last frame, a capture's star for several frames, with the
    cell its POI respawned at."""
    from bfc.coordinator.results.episode import Episode

    cells = [[(0, 0), (1, 1), (2, 2), (3, 3)] for _ in range(101)]
    for t in range(11, 101):  # slot 1, captured at the end of step 10, respawns at (9, 9)
        cells[t][1] = (9, 9)
    captures = [[] for _ in range(100)]
    captures[10] = [(1, (1, 1))]
    episode = Episode("published", 0, pois=cells, captures=captures,
                      rewards=[int(t == 10) for t in range(100)])
    assert replay_draw.frame_caption(episode, 0) == "step 0/100   captured so far 0"
    assert replay_draw.frame_caption(episode, 11) == "step 11/100   captured so far 1"
    assert replay_draw.frame_caption(episode, 100).endswith("G = 1")
    assert replay_draw.recent_captures(episode, 10) == []
    for t in range(11, 11 + replay_draw.STAR_FRAMES):
        assert replay_draw.recent_captures(episode, t) == [(1, (1, 1), (9, 9), t - 11)]
    assert replay_draw.recent_captures(episode, 11 + replay_draw.STAR_FRAMES) == []


# -- the default episode ------------------------------------------------------------------------

#: the run whose rows and logging teams the default-episode tests store: stepwise, seed 5,
#: published sensing, 40 generations; these generations logged G = 1, every other one G = 0
LOGGED_RUN = RunConfig("stepwise", seed=5, sensing=0, generations=40, evaluation_episodes=2)
SCORED = [4, 7, 8, 13, 16, 27, 33, 37, 38]


@functools.cache
def logged_run() -> tuple[list[GenerationRecord], dict[int, tuple]]:
    """LOGGED_RUN's generation rows and every generation's logging team, run in process as
    the coordinator runs it (coordinator/service/applying.py stores the team of generation
    step - 1 before applying the step)."""
    run = Run(1, LOGGED_RUN)
    records, teams = [], {}
    while not run.finished:
        batch = run.next_batch()
        if run.step >= 1:
            teams[run.step - 1] = run.logging_team()
        record = run.apply(rollout(batch.move_populations, batch.target_populations,
                                   batch.move_members, batch.target_members, batch.seeds,
                                   batch.sensing))
        if record is not None:
            records.append(record)
    assert [r.generation for r in records] == list(range(40))
    assert [r.generation for r in records if r.score > 0] == SCORED
    assert {r.score for r in records} == {0.0, 1.0}
    return records, teams


def write_database(path: Path, stored: list[list[int]]) -> Path:
    """A results database of one completed copy of LOGGED_RUN for each entry of ``stored``
    (run ids 1, 2, ...): all 40 generation rows, and the logging teams of those generations
    only (the coordinator stores every 100th and the last)."""
    records, teams = logged_run()
    db = open_database(path)
    store = ResultsStore(db, "ereplays")
    store.create_experiment("bfc-coordinator start --variant stepwise --seed 5", "0", "host")
    ids = store.create_runs([(LOGGED_RUN, "published")] * len(stored), "0")
    for run_id, generations in zip(ids, stored, strict=True):
        for record in records:
            store.add_generation(run_id, record, record.generation + 1)
        for generation in generations:
            store.add_logging_team(run_id, generation, *teams[generation])
        store.set_status(run_id, "completed")
    store.flush()
    db.close()
    return path


#: per run (ids 1-5): the stored generations, the default one and its label's reason
DEFAULTS = [
    # the last 5 stored: 20 30 33 35 39 logged 0 0 1 0 0; 4 (G = 1) is not among them
    ([4, 20, 30, 33, 35, 39], 33, "the best of the last 5 stored"),
    # 20 30 33 37 39 logged 0 0 1 1 0: a tie, to the latest
    ([4, 20, 30, 33, 37, 39], 37, "the best of the last 5 stored (the latest of 2 tied)"),
    # fewer than 5 stored: all of them count (4: G = 1, 9: G = 0)
    ([4, 9], 4, "the best of the 2 stored"),
    ([39], 39, "the only one stored"),
    # all five logged 0: the latest of a five-way tie
    ([0, 1, 2, 3, 5, 6], 6, "the best of the last 5 stored (the latest of 5 tied)"),
]


@pytest.fixture(scope="module")
def stored_teams(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_database(tmp_path_factory.mktemp("defaults") / "teams.db",
                          [stored for stored, _, _ in DEFAULTS])


def test_the_default_replay_is_the_best_logged_of_the_last_five_stored(stored_teams) -> None:
    reader = open_read_only(stored_teams)
    try:
        for run_id, (stored, generation, why) in enumerate(DEFAULTS, start=1):
            assert report_queries.replay_generations(reader, run_id) == stored
            shown = replay.replay_generation(reader, run_id, None)
            assert shown.label == f"generation {generation}, {why}", run_id
            expected = 1 if generation in SCORED else 0
            assert shown.stored_score == expected and shown.episode.score == expected
            assert shown.title() == f"run {run_id} (stepwise, seed 5), {shown.label}"
        # --generation picks exactly that one, and says nothing more
        shown = replay.replay_generation(reader, 2, 39)
        assert (shown.label, shown.stored_score, shown.episode.score) == ("generation 39", 0, 0)
        shown = replay.replay_generation(reader, 2, 4)  # outside the last 5: still exactly it
        assert (shown.label, shown.episode.score) == ("generation 4", 1)
    finally:
        reader.close()


def test_the_replay_command_names_its_choice(stored_teams, tmp_path: Path) -> None:
    out = tmp_path / "default.json"
    done = CliRunner().invoke(results_app, ["replay", "2", "--db", str(stored_teams),
                                            "--out", str(out)])
    assert done.exit_code == 0, done.output
    assert done.output == (f"wrote {out}: run 2 (stepwise, seed 5), generation 37, the best of "
                           "the last 5 stored (the latest of 2 tied), G = 1, stored score 1\n")
    written = replay.read_json(out)
    assert written["label"] == "generation 37, the best of the last 5 stored (the latest of 2 tied)"
    # what the page draws it with, from replay_draw (their one source)
    assert written["drawing"] == {"legend": list(replay_draw.LEGEND),
                                  "target_names": [">P", ">R1", ">R2", ">R3"],
                                  "star_frames": 6}
    out = tmp_path / "asked.json"
    done = CliRunner().invoke(results_app, ["replay", "2", "--db", str(stored_teams),
                                            "--generation", "39", "--out", str(out)])
    assert done.exit_code == 0, done.output
    assert json.loads(out.read_text())["label"] == "generation 39"
    done = CliRunner().invoke(results_app, ["replay", "2", "--db", str(stored_teams),
                                            "--generation", "34", "--out", str(out)])
    assert done.exit_code == 2 and "nearest 33" in done.output
    help_text = CliRunner().invoke(results_app, ["replay", "--help"], terminal_width=200).output
    assert f"of the last {replay.DEFAULT_CANDIDATES} stored" in " ".join(help_text.split())


def test_an_older_replay_file_gets_the_drawing(tmp_path: Path) -> None:
    path = tmp_path / "old.json"
    path.write_text(json.dumps({"label": "generation 5900", "episode": {}}))
    assert replay.read_json(path)["drawing"] == replay.drawing()
