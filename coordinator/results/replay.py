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

Which logging episode is shown when no ``--generation`` is given (:func:`default_generation`):
of the run's last :data:`DEFAULT_CANDIDATES` stored logging teams, the one whose generation
logged the highest score (docs/method.md §5.2: the logged score is that episode's G); ties go to
the latest. The last team alone is one noisy episode, often G = 0 even in a converged run; the
last few stay near the run's end and show what the converged team does. The replay's label says
so: "generation 5900, the best of the last 5 stored".

A replay's title names its run by its arm (common/arms.py: the variant and the settings that
differ among the database's runs) and seed, as every other output names a run. Its JSON
carries what the page needs to draw it as the GIF does (:func:`drawing`: the legend, the
target names, how long a capture's star stays), from replay_draw.py, their one source.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from bfc.common.arms import arm_labels, readable_settings_of
from bfc.common.constants import N_MOVES, N_OBS, N_ROVERS, N_TARGET_TYPES
from bfc.common.errors import BfcError
from bfc.common.parameters import DEFAULT_DOMAIN
from bfc.common.rng import stream_seeds
from bfc.coordinator.results import replay_draw
from bfc.coordinator.results.episode import Episode, step_episode
from bfc.coordinator.science.dirichlet_sampling import sample_into
from bfc.coordinator.store.reads import ResultsReader
from bfc.coordinator.store.run_config import config_from_json

#: purpose of the seeds of ``--final`` replays (outside common/rng.py's run purposes 0-6)
PURPOSE_REPLAY_FINAL = 100
#: the default replay is the best of this many last stored logging teams
DEFAULT_CANDIDATES = 5


class ReplayError(BfcError):
    """Nothing stored to replay what was asked."""


@dataclass
class Replay:
    """One episode and what it is: the run, which team, and the score the database logged."""

    run_id: int
    variant: str
    run_seed: int
    #: "generation 5900" (asked for), "generation 5900, the best of the last 5 stored" (the
    #: default) or "final distributions, sample seed 0"
    label: str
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
                "database": self.database, "drawing": drawing(),
                "episode": self.episode.as_json()}


def drawing() -> dict[str, Any]:
    """What the page draws a replay with, as the GIF does (replay_draw.py)."""
    return {"legend": list(replay_draw.LEGEND), "target_names": list(replay_draw.TARGET_NAMES),
            "star_frames": replay_draw.STAR_FRAMES}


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


def default_generation(reader: ResultsReader, run_id: int, stored: list[int]) -> tuple[int, str]:
    """(generation, why) of the default replay among the ``stored`` generations (ascending):
    the highest logged score of the last DEFAULT_CANDIDATES, ties to the latest; a generation
    with no finite logged score ranks below every score."""
    candidates = stored[-DEFAULT_CANDIDATES:]
    scores = {g: reader.generation_score(run_id, g) for g in candidates}

    def rank(generation: int) -> tuple[float, int]:
        score = scores[generation]
        return (-math.inf if score is None else score, generation)

    chosen = max(candidates, key=rank)
    among = (f"the last {len(candidates)} stored" if len(candidates) < len(stored)
             else f"the {len(candidates)} stored")
    if len(candidates) == 1:
        return chosen, "the only one stored"
    if scores[chosen] is None:
        return chosen, f"the latest of {among}, none of which has a logged score"
    tied = sum(rank(g)[0] == rank(chosen)[0] for g in candidates)
    why = f"the best of {among}"
    return chosen, why + (f" (the latest of {tied} tied)" if tied > 1 else "")


def replay_generation(reader: ResultsReader, run_id: int, generation: int | None) -> Replay:
    """The logging episode of ``generation``, exactly; None: the default one
    (:func:`default_generation`), its label saying why it was chosen."""
    row = _run(reader, run_id)
    stored = reader.replay_generations(run_id)
    if not stored:
        raise ReplayError(f"run {run_id} stored no logging teams (a database older than "
                          "schema version 2, or rebuilt from CSVs)")
    label = f"generation {generation}"
    if generation is None:
        generation, why = default_generation(reader, run_id, stored)
        label = f"generation {generation}, {why}"
    team = reader.logging_team(run_id, generation)
    if team is None:
        near = min(stored, key=lambda g: abs(g - generation))
        raise ReplayError(f"run {run_id} stored no logging team of generation {generation}; "
                          f"it has {len(stored)} ({stored[0]}, ..., {stored[-1]}; nearest "
                          f"{near})")
    move, target, seed = team
    episode = team_episode(move, target, seed, row["sensing"])
    return Replay(run_id, row["variant"], row["seed"], label, episode,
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
    """A replay written by :func:`write_json`; one written before its JSON carried
    ``"drawing"`` gets today's."""
    with open(path) as handle:
        replay = json.load(handle)
    replay.setdefault("drawing", drawing())
    return replay
