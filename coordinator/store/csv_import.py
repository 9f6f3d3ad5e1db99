"""A results database rebuilt from the committed CSVs of a sweep (docs/results/README.md).

The CSVs hold the runs, the final evaluations and every logged score; the other generation
columns (critic F, critic error, fitness statistics) and the checkpoints were not committed,
so they are NULL here. Enough for ``bfc-results table``, ``curves``, ``compare`` and
``report`` (which then says that the critic panels have no data).
"""

from __future__ import annotations

import csv
import gzip
from pathlib import Path

from bfc.common.errors import StorageError
from bfc.coordinator.store.results_store import now_text, open_database


def _rows(path: Path):
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt", newline="") as handle:
        yield from csv.DictReader(handle)


def rebuild(out: Path, runs: Path, scores: Path, evaluations: Path | None, command: str,
            code_version: str, host: str,
            experiment_id: str = "rebuilt-from-csv") -> dict[str, int]:
    """Write a new database at ``out`` (which must not exist); returns row counts."""
    if out.exists():
        raise StorageError(f"{out} exists; refusing to overwrite it")
    db = open_database(out)
    counts = {"runs": 0, "generations": 0, "evaluations": 0}
    with db.atomic():
        db["experiments"].insert({"id": experiment_id, "created_at": now_text(),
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
        batch = []
        for row in _rows(scores):
            batch.append((int(row["run_id"]), int(row["generation"]), float(row["score"])))
            if len(batch) >= 50_000:
                _insert_scores(db, batch)
                counts["generations"] += len(batch)
                batch = []
        _insert_scores(db, batch)
        counts["generations"] += len(batch)
        if evaluations is not None:
            for row in _rows(evaluations):
                db["evaluations"].insert({
                    "run_id": int(row["run_id"]), "episodes": int(row["episodes"]),
                    "mean_return": float(row["mean_return"]),
                    "sd_return": float(row["sd_return"]), "created_at": row["created_at"]})
                counts["evaluations"] += 1
    db.close()
    return counts


def _insert_scores(db, batch: list[tuple[int, int, float]]) -> None:
    db.conn.executemany(
        "insert into generations (run_id, generation, score) values (?, ?, ?)", batch)
