"""A results database rebuilt from the committed CSVs of a sweep (docs/results/README.md).

The CSVs hold the runs, the final evaluations and every logged score; a scores CSV may carry
more columns of the generations table (``critic_f``, ``critic_error``...), which are loaded
too. The columns and the checkpoints that were not committed are NULL or absent here. Enough
for ``bfc-results table``, ``curves``, ``compare`` and ``report`` (which then says that the
critic panels have no data). A replays file (JSON: ``{"teams": [{"run_id", "generation",
"seed", "move_policies", "target_policies"}]}``, the policies as base64 of the stored float32
bytes; docs/results/tools/export_replays.py writes it) restores stored logging teams, so that
``bfc-results replay`` and the report's replays work on the rebuilt database.
"""

from __future__ import annotations

import base64
import csv
import gzip
import itertools
import json
from pathlib import Path

from bfc.common.constants import N_MOVES, N_OBS, N_ROVERS, N_TARGET_TYPES
from bfc.common.errors import StorageError
from bfc.coordinator.store.results_store import now_text, open_database

#: generations columns a scores CSV may carry beside run_id, generation and score
EXTRA_COLUMNS = ("trace_lambda", "mean_fitness", "best_fitness", "mean_return", "best_return",
                 "critic_f", "critic_error")
#: bytes of one logging team's policies (float32, as logging_teams stores them)
TEAM_BYTES = {"move_policies": N_ROVERS * N_OBS * N_MOVES * 4,
              "target_policies": N_ROVERS * N_OBS * N_TARGET_TYPES * 4}


def _rows(path: Path):
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt", newline="") as handle:
        yield from csv.DictReader(handle)


def rebuild(out: Path, runs: Path, scores: Path, evaluations: Path | None, command: str,
            code_version: str, host: str, experiment_id: str = "rebuilt-from-csv",
            replays: Path | None = None, study: Path | None = None) -> dict[str, int]:
    """Write a new database at ``out`` (which must not exist); returns row counts. The
    experiment is dated by its first run's ``created_at`` (the same file gives the same
    database, and pages built from it)."""
    if out.exists():
        raise StorageError(f"{out} exists; refusing to overwrite it")
    first = min((row["created_at"] for row in _rows(runs) if row["created_at"]),
                default=now_text())
    db = open_database(out)
    counts = {"runs": 0, "generations": 0, "evaluations": 0}
    with db.atomic():
        db["experiments"].insert({"id": experiment_id, "created_at": first,
                                  "command": command, "code_version": code_version,
                                  "host": host})
        for row in _rows(runs):
            done = int(row["generations"]) if row["status"] == "completed" else 0
            db["runs"].insert({
                "id": int(row["run_id"]), "experiment_id": experiment_id,
                "variant": row["variant"], "seed": int(row["seed"]), "sensing": row["sensing"],
                "generations": int(row["generations"]), "generations_done": done,
                "status": row["status"], "config": row["config"],
                "code_version": row["code_version"], "created_at": row["created_at"],
                "updated_at": row["finished_at"] or row["created_at"],
                "finished_at": row["finished_at"] or None})
            counts["runs"] += 1
        counts["generations"] = _load_scores(db, scores)
        if evaluations is not None:
            for row in _rows(evaluations):
                db["evaluations"].insert({
                    "run_id": int(row["run_id"]), "episodes": int(row["episodes"]),
                    "mean_return": float(row["mean_return"]),
                    "sd_return": float(row["sd_return"]), "created_at": row["created_at"]})
                counts["evaluations"] += 1
        if replays is not None:
            counts["replays"] = _load_replays(db, replays)
        if study is not None:  # a study's [decide] design (docs/method.md §9), as JSON
            design = json.loads(Path(study).read_text())
            db["studies"].insert({"experiment_id": experiment_id,
                                  "design": json.dumps(design, sort_keys=True),
                                  "created_at": first})
            counts["study designs"] = 1
    db.close()
    return counts


def _number(text: str) -> float | None:
    return None if text == "" else float(text)


def _load_scores(db, path: Path) -> int:
    """Insert the scores CSV's rows (and its EXTRA_COLUMNS); returns how many."""
    rows = _rows(path)
    first = next(rows, None)
    if first is None:
        return 0
    columns = ["score"] + [column for column in EXTRA_COLUMNS if column in first]
    statement = (f"insert into generations (run_id, generation, {', '.join(columns)}) "
                 f"values ({', '.join('?' * (len(columns) + 2))})")
    count, batch = 0, []
    for row in itertools.chain([first], rows):
        batch.append((int(row["run_id"]), int(row["generation"]),
                      *(_number(row[column]) for column in columns)))
        if len(batch) >= 50_000:
            db.conn.executemany(statement, batch)
            count, batch = count + len(batch), []
    db.conn.executemany(statement, batch)
    return count + len(batch)


def _load_replays(db, path: Path) -> int:
    """Insert the replays file's logging teams; returns how many. StorageError for an
    unreadable file, a malformed team, or one of a generation the scores do not have."""
    try:
        teams = json.loads(path.read_text())["teams"]
        rows = [_team_row(team) for team in teams]
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as error:
        detail = f"no key {error}" if isinstance(error, KeyError) else str(error)
        raise StorageError(f"cannot read the replays file {path}: {detail}") from None
    for row in rows:
        found = db.execute("select count(*) from generations where run_id = ? and "
                           "generation = ?", [row["run_id"], row["generation"]])
        if found.fetchone()[0] != 1:
            raise StorageError(
                f"{path}: run {row['run_id']} generation {row['generation']} is not in the "
                "scores CSV; a replays file belongs with the CSVs of the same sweep")
        db["logging_teams"].insert(row)
    return len(rows)


def _team_row(team: dict) -> dict:
    """A logging_teams row from one team of a replays file (ValueError if malformed)."""
    row = {"run_id": int(team["run_id"]), "generation": int(team["generation"]),
           "seed": str(int(team["seed"]))}
    for column, size in TEAM_BYTES.items():
        row[column] = base64.b64decode(team[column], validate=True)
        if len(row[column]) != size:
            raise ValueError(f"run {row['run_id']} generation {row['generation']}: {column} "
                             f"has {len(row[column])} bytes, expected {size}")
    return row
