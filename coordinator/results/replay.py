"""Replays of stored episodes (``bfc-results replay``, and the report's animations).

What is stored (schema version 2, written by the coordinator's loop):
- ``logging_teams``: every K-th generation's logging team (K = ServiceSettings.replay_every,
  100 by default, plus generation 0 and the last): the 4 move and 4 target policies exactly as
  the batch carried them (float32, 4 x (80 x 5 + 80 x 4) x 4 B = 11,520 B) and the episode's
  seed. Re-stepping them (episode.py) gives the logging episode bit for bit, so its score is
  the stored ``score`` of that generation (tests/results/test_replays.py).
- ``final_states``: the final Dirichlet parameters (float64, about 23 KB). ``--final``
  samples a team from them with the stream seeds of (run seed, PURPOSE_REPLAY_FINAL,
  sample seed), and draws the episode seed from the same stream: the sample seed is printed
  on the replay, so the picture can be made again.
At 6000 generations a run stores 61 logging teams: 61 x 11,547 + 23,048 = about 727 KB.

A replay's title names its run by its arm (common/arms.py: the variant and the settings that
differ among the database's runs) and seed, as every other output names a run.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

import numpy as np

from bfc.common.arms import arm_labels, readable_settings_of
from bfc.common.constants import N_MOVES, N_OBS, N_ROVERS, N_TARGET_TYPES
from bfc.common.errors import BfcError
from bfc.common.parameters import DEFAULT_DOMAIN
from bfc.common.rng import stream_seeds
from bfc.coordinator.results.episode import Episode, step_episode
from bfc.coordinator.science.dirichlet_sampling import sample_into
from bfc.coordinator.store.reads import ResultsReader
from bfc.coordinator.store.run_config import config_from_json

#: purpose of the seeds of ``--final`` replays (outside common/rng.py's run purposes 0-6)
PURPOSE_REPLAY_FINAL = 100


class ReplayError(BfcError):
    """Nothing stored to replay what was asked."""


@dataclass
class Replay:
    """One episode and what it is: the run, which team, and the score the database logged."""

    run_id: int
    variant: str
    run_seed: int
    label: str  #: "generation 5999" or "final distributions, sample seed 0"
    episode: Episode
    stored_score: float | None  #: the generation's logged score (None for --final)
    database: str = ""  #: where the team was stored
    #: the run's arm: its variant and the settings that differ among the database's runs
    arm: str = ""

    def title(self) -> str:
        return f"run {self.run_id} ({self.arm or self.variant}, seed {self.run_seed}), {self.label}"

    def as_json(self) -> dict[str, Any]:
        return {"run_id": self.run_id, "variant": self.variant, "run_seed": self.run_seed,
                "label": self.label, "title": self.title(), "stored_score": self.stored_score,
                "database": self.database,
                "episode": self.episode.as_json()}


def arm_of(reader: ResultsReader, run_id: int) -> str:
    """The run's arm label (common/arms.py), among every run of the database."""
    configs = reader.run_configs()
    runs = [{**run, "settings": readable_settings_of(run, configs.get(run["run_id"]))}
            for run in reader.run_summaries()]
    return arm_labels(runs).get(run_id, "")


def team_episode(move: np.ndarray, target: np.ndarray, seed: int, sensing: str) -> Episode:
    """Step the team (float32[4, 80, 5], float32[4, 80, 4]) through episode ``seed``."""
    return step_episode([move[i].tolist() for i in range(N_ROVERS)],
                        [target[i].tolist() for i in range(N_ROVERS)], seed, sensing)


def _run(reader: ResultsReader, run_id: int) -> dict[str, Any]:
    row = reader.run_row(run_id)
    if row is None:
        raise ReplayError(f"there is no run {run_id} in {reader.path}")
    try:
        domain = config_from_json(row["config"]).parameters.domain
    except (TypeError, ValueError, BfcError):
        domain = DEFAULT_DOMAIN  # an unreadable config: the replay's own checks speak
    if domain != DEFAULT_DOMAIN:
        raise ReplayError(
            f"run {run_id} is of another domain ({domain.grid_rows} x {domain.grid_cols} grid, "
            f"{domain.rovers} rovers, {domain.pois} POIs, coupling {domain.coupling}, "
            f"{domain.steps} steps); replays draw docs/method.md's domain only")
    return row


def replay_generation(reader: ResultsReader, run_id: int, generation: int | None) -> Replay:
    """The logging episode of ``generation`` (default: the last one stored), exactly."""
    row = _run(reader, run_id)
    stored = reader.replay_generations(run_id)
    if not stored:
        raise ReplayError(f"run {run_id} stored no logging teams (a database older than "
                          "schema version 2, or rebuilt from CSVs)")
    if generation is None:
        generation = stored[-1]
    team = reader.logging_team(run_id, generation)
    if team is None:
        near = min(stored, key=lambda g: abs(g - generation))
        raise ReplayError(f"run {run_id} stored no logging team of generation {generation}; "
                          f"it has {len(stored)} ({stored[0]}, ..., {stored[-1]}; nearest "
                          f"{near})")
    move, target, seed = team
    episode = team_episode(move, target, seed, row["sensing"])
    return Replay(run_id, row["variant"], row["seed"], f"generation {generation}", episode,
                  reader.generation_score(run_id, generation), str(reader.path),
                  arm_of(reader, run_id))


def final_team(move_alpha: np.ndarray, target_alpha: np.ndarray, run_seed: int,
               sample_seed: int) -> tuple[np.ndarray, np.ndarray, int]:
    """A team of fresh samples of the final distributions, and its episode seed."""
    seeds = stream_seeds(run_seed, PURPOSE_REPLAY_FINAL, sample_seed, 2 * N_ROVERS + 1)
    move = np.empty((N_ROVERS, 1, N_OBS, N_MOVES))
    target = np.empty((N_ROVERS, 1, N_OBS, N_TARGET_TYPES))
    for rover in range(N_ROVERS):
        sample_into(move_alpha[rover], seeds[rover], move[rover])
        sample_into(target_alpha[rover], seeds[N_ROVERS + rover], target[rover])
    # float32, as every batch carries policies to the rollout
    return (move[:, 0].astype(np.float32), target[:, 0].astype(np.float32),
            int(seeds[2 * N_ROVERS]))


def replay_final(reader: ResultsReader, run_id: int, sample_seed: int = 0) -> Replay:
    """An episode of a team sampled from the run's final distributions."""
    row = _run(reader, run_id)
    alphas = reader.final_distributions(run_id)
    if alphas is None:
        raise ReplayError(f"run {run_id} has no final distributions stored (not completed, "
                          "or a database older than schema version 2)")
    move, target, seed = final_team(*alphas, row["seed"], sample_seed)
    episode = team_episode(move, target, seed, row["sensing"])
    return Replay(run_id, row["variant"], row["seed"],
                  f"final distributions, sample seed {sample_seed}", episode, None,
                  str(reader.path), arm_of(reader, run_id))


def write_json(replay: Replay, path) -> None:
    with open(path, "w") as handle:
        json.dump(replay.as_json(), handle)


def read_json(path) -> dict[str, Any]:
    with open(path) as handle:
        return json.load(handle)
