"""Merge a trajwise/trajwise_kalman sweep into the committed per-sensing files (issue 12).

    python docs/results/tools/merge_trajwise.py SENSING NEW.db MERGED.db

Reads docs/results/SENSING-{runs,evaluations}.csv and -scores.csv.gz (110 runs) and the
completed runs of NEW.db. Checks that NEW.db's trajwise_kalman runs logged exactly the scores of
the committed (old) trajwise runs of the same seeds, and prints the result of that check. Then
writes MERGED.db (a results database holding only scores and evaluations, enough for
``bfc-results table`` and ``curves``) and rewrites the three CSV files: the old trajwise runs
(ids 91-100) are replaced by NEW.db's trajwise runs under the same ids, and NEW.db's
trajwise_kalman runs are appended as ids 111-120. Every other row is copied unchanged.
"""

from __future__ import annotations

import csv
import gzip
import io
import sqlite3  # noqa: TID251 - a one-off read-only script outside the service
import sys
from pathlib import Path

from bfc.coordinator.run_records import EvaluationRecord, GenerationRecord, RunConfig
from bfc.coordinator.store.results_store import ResultsStore, open_database

FOLDER = Path(__file__).resolve().parent.parent


def read_csv(path: Path) -> list[dict[str, str]]:
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt", newline="") as handle:
        return list(csv.DictReader(handle))


def main(sensing: str, new_db: Path, merged_db: Path) -> None:
    runs = read_csv(FOLDER / f"{sensing}-runs.csv")
    evaluations = {row["run_id"]: row for row in read_csv(FOLDER / f"{sensing}-evaluations.csv")}
    scores: dict[str, list[tuple[int, str]]] = {}
    for row in read_csv(FOLDER / f"{sensing}-scores.csv.gz"):
        scores.setdefault(row["run_id"], []).append((int(row["generation"]), row["score"]))

    new = sqlite3.connect(f"file:{new_db}?mode=ro", uri=True)
    new.row_factory = sqlite3.Row
    new_runs = {(r["variant"], r["seed"]): dict(r) for r in new.execute(
        "select id as run_id, variant, seed, sensing, generations, status, config, code_version,"
        " created_at, finished_at from runs where status = 'completed'")}
    assert len(new_runs) == 20 and all(r["sensing"] == sensing for r in new_runs.values())

    def new_scores(run_id: int) -> list[tuple[int, str]]:
        return [(g, str(int(s)) if float(s).is_integer() else repr(s)) for g, s in new.execute(
            "select generation, score from generations where run_id = ? order by generation",
            (run_id,))]

    def new_evaluation(run_id: int) -> dict[str, str]:
        row = new.execute("select episodes, mean_return, sd_return, created_at from evaluations "
                          "where run_id = ?", (run_id,)).fetchone()
        return {"episodes": str(row[0]), "mean_return": f"{row[1]:.15g}",
                "sd_return": f"{row[2]:.15g}", "created_at": row[3]}

    # The check: trajwise_kalman now = trajwise before, score for score and evaluation.
    same = 0
    for row in runs:
        if row["variant"] != "trajwise":
            continue
        kalman = new_runs["trajwise_kalman", int(row["seed"])]
        ours = new_scores(kalman["run_id"])
        theirs = [(g, s) for g, s in sorted(scores[row["run_id"]])]
        old_eval = evaluations[row["run_id"]]
        new_eval = new_evaluation(kalman["run_id"])
        equal = ours == theirs and float(old_eval["mean_return"]) == float(
            new_eval["mean_return"]) and float(old_eval["sd_return"]) == float(
            new_eval["sd_return"])
        same += equal
        print(f"seed {row['seed']}: trajwise_kalman == old trajwise: {equal}")
    print(f"{same} of 10 seeds identical")

    merged_runs, merged_scores, merged_evals = [], {}, {}
    for row in runs:
        if row["variant"] == "trajwise":
            source = new_runs["trajwise", int(row["seed"])]
            merged_runs.append({**{k: str(v) for k, v in source.items()}, "run_id": row["run_id"]})
            merged_scores[row["run_id"]] = new_scores(source["run_id"])
            merged_evals[row["run_id"]] = {"run_id": row["run_id"],
                                           **new_evaluation(source["run_id"])}
        else:
            merged_runs.append(row)
            merged_scores[row["run_id"]] = sorted(scores[row["run_id"]])
            merged_evals[row["run_id"]] = evaluations[row["run_id"]]
    next_id = max(int(r["run_id"]) for r in runs) + 1
    for seed in range(10):
        source = new_runs["trajwise_kalman", seed]
        run_id = str(next_id + seed)
        merged_runs.append({**{k: str(v) for k, v in source.items()}, "run_id": run_id})
        merged_scores[run_id] = new_scores(source["run_id"])
        merged_evals[run_id] = {"run_id": run_id, **new_evaluation(source["run_id"])}

    columns = list(runs[0])
    with open(FOLDER / f"{sensing}-runs.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, columns, lineterminator="\n")
        writer.writeheader()
        writer.writerows({k: r[k] for k in columns} for r in merged_runs)
    eval_columns = ["run_id", "episodes", "mean_return", "sd_return", "created_at"]
    with open(FOLDER / f"{sensing}-evaluations.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, eval_columns, lineterminator="\n")
        writer.writeheader()
        writer.writerows({k: merged_evals[r["run_id"]][k] for k in eval_columns}
                         for r in merged_runs)
    text = io.StringIO()
    text.write("run_id,generation,score\n")
    for r in merged_runs:
        for generation, score in merged_scores[r["run_id"]]:
            text.write(f"{r['run_id']},{generation},{score}\n")
    with gzip.GzipFile(FOLDER / f"{sensing}-scores.csv.gz", "wb", mtime=0) as handle:
        handle.write(text.getvalue().encode())

    merged_db.unlink(missing_ok=True)
    db = open_database(merged_db)
    store = ResultsStore(db, "merged")
    store.create_experiment("merge_trajwise.py", "merged", "merge")
    code = {"published": 0, "corrected": 1}[sensing]
    configs = [(RunConfig(r["variant"], int(r["seed"]), code, int(r["generations"])), sensing)
               for r in merged_runs]
    ids = store.create_runs(configs, "merged")
    for run_id, r in zip(ids, merged_runs, strict=True):
        for generation, score in merged_scores[r["run_id"]]:
            store.add_generation(run_id, GenerationRecord(
                generation, float(score), None, 0.0, 0.0, 0.0, 0.0, None, None, 0.0),
                generation + 1)
        store.set_status(run_id, "completed")
        e = merged_evals[r["run_id"]]
        store.add_evaluation(run_id, EvaluationRecord(
            int(e["episodes"]), float(e["mean_return"]), float(e["sd_return"])))
    store.flush()
    db.close()


if __name__ == "__main__":
    main(sys.argv[1], Path(sys.argv[2]), Path(sys.argv[3]))
