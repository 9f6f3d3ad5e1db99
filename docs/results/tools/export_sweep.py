"""Export a finished sweep's database as the committed CSVs that `bfc-results rebuild-db` reads.

    python docs/results/tools/export_sweep.py SOURCE.db PREFIX

Writes PREFIX-runs.csv, PREFIX-scores.csv.gz and PREFIX-evaluations.csv in the formats of
docs/results/published-*.csv (docs/results/README.md, "Files"): the runs as stored (their
config and code version included), every logged score (integers as integers, other values
exactly, by repr), the final evaluations. Only completed runs; the export refuses a sweep with
an unfinished run. Used for deploy/examples/coupling-study-*.csv.
"""

from __future__ import annotations

import argparse
import csv
import gzip
import io
import sys
from pathlib import Path

from bfc.coordinator.store.reads.reader import open_read_only

RUN_COLUMNS = ("run_id", "variant", "seed", "sensing", "generations", "status", "config",
               "code_version", "created_at", "finished_at")
EVALUATION_COLUMNS = ("run_id", "episodes", "mean_return", "sd_return", "created_at")


def score_text(value: float) -> str:
    return str(int(value)) if float(value).is_integer() else repr(value)


def main(source: Path, prefix: Path) -> None:
    reader = open_read_only(source)
    runs = [reader.run_row(row["run_id"]) for row in reader.run_summaries()]
    unfinished = [run["id"] for run in runs if run["status"] != "completed"]
    if unfinished:
        sys.exit(f"error: runs {unfinished} of {source} are not completed; finish them first "
                 "(bfc-coordinator resume)")
    with open(f"{prefix}-runs.csv", "w", newline="") as handle:
        writer = csv.writer(handle, lineterminator="\n")
        writer.writerow(RUN_COLUMNS)
        for run in runs:
            writer.writerow([run["id"], *(run[column] for column in RUN_COLUMNS[1:])])
    text = io.StringIO()
    text.write("run_id,generation,score\n")
    for run in runs:
        for row in reader.generation_rows(run["id"]):
            text.write(f"{run['id']},{row['generation']},{score_text(row['score'])}\n")
    with gzip.GzipFile(f"{prefix}-scores.csv.gz", "wb", mtime=0) as handle:
        handle.write(text.getvalue().encode())
    with open(f"{prefix}-evaluations.csv", "w", newline="") as handle:
        writer = csv.writer(handle, lineterminator="\n")
        writer.writerow(EVALUATION_COLUMNS)
        for row in reader.db.execute(
                "select run_id, episodes, mean_return, sd_return, created_at from evaluations "
                "order by run_id"):
            writer.writerow([row[0], row[1], repr(row[2]), repr(row[3]), row[4]])
    print(f"wrote {prefix}-runs.csv ({len(runs)} runs), -scores.csv.gz, -evaluations.csv")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", type=Path, help="the sweep's database")
    parser.add_argument("prefix", type=Path, help="e.g. deploy/examples/coupling-study")
    arguments = parser.parse_args()
    main(arguments.source, arguments.prefix)
