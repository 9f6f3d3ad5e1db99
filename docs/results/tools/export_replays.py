"""Export a rerun's stored logging teams and critic columns for the committed results.

    python docs/results/tools/export_replays.py SOURCE.db

SOURCE.db holds one run that was run again from the committed sweep (the runs are
deterministic): `bidi_ens_td_lambda` seed 0 with published sensing, run 1 of
published-runs.csv (docs/results/README.md, "The report page and a replay"). The export first
checks that the rerun logged exactly the committed scores of run 1 (every generation, bit for
bit) and the same final evaluation, and refuses otherwise. Then it writes, under run id 1:

- published-replays.json: the logging teams of GENERATIONS only (the ones the committed
  outputs show), the policies as base64 of the stored float32 bytes, with the episode seeds;
  ``bfc-results rebuild-db --replays`` loads them;
- published-run1-generations.csv.gz: run 1's score, critic F and critic error per generation,
  for the page of that run (report-bidi_ens_td_lambda-seed0.html).
"""

from __future__ import annotations

import argparse
import base64
import csv
import gzip
import io
import json
import sys
from pathlib import Path

from bfc.coordinator.store.reads.reader import open_read_only

FOLDER = Path(__file__).resolve().parent.parent
#: the committed run, and the generations whose teams the committed outputs show: 5900 (the
#: GIF and report.html's replay) and 5999 (the last; the default replay, of the two, is 5900's)
RUN_ID = 1
GENERATIONS = (5900, 5999)
COLUMNS = ("score", "critic_f", "critic_error")
#: how the rerun was made (its scratch database named by its file name only)
COMMAND = ("bfc-coordinator start --variant bidi_ens_td_lambda --runs 1 --seed 0 "
           "--generations 6000 --sensing published --db replay-source.db --workers 1 --quiet")


def _committed(name: str) -> list[dict[str, str]]:
    path = FOLDER / name
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt", newline="") as handle:
        return [row for row in csv.DictReader(handle) if row["run_id"] == str(RUN_ID)]


def _text(value: float | None) -> str:
    if value is None:
        return ""
    return str(int(value)) if float(value).is_integer() else repr(value)


def check_same_run(reader, source_id: int) -> str:
    """Refuse (SystemExit) unless the source run logged the committed run's scores and
    evaluation exactly; returns the source run's code version."""
    committed = sorted((int(row["generation"]), float(row["score"]))
                       for row in _committed("published-scores.csv.gz"))
    rows = reader.generation_rows(source_id)
    ours = [(row["generation"], row["score"]) for row in rows]
    if ours != committed:
        differing = sum(a != b for a, b in zip(ours, committed, strict=False))
        sys.exit(f"error: the source run's {len(ours)} scores are not run {RUN_ID}'s "
                 f"{len(committed)} committed ones ({differing} differ)")
    evaluation = _committed("published-evaluations.csv")[0]
    stored = reader.db.execute("select mean_return, sd_return from evaluations where "
                               "run_id = ?", [source_id]).fetchone()
    if stored is None or stored[0] != float(evaluation["mean_return"]) or (
            f"{stored[1]:.15g}" != evaluation["sd_return"]):
        sys.exit(f"error: the source run's final evaluation {stored} is not the committed "
                 f"{evaluation['mean_return']}, {evaluation['sd_return']}")
    print(f"the source run logged run {RUN_ID}'s {len(committed)} committed scores bit for "
          f"bit, and its final evaluation ({evaluation['mean_return']})")
    return str(reader.run_row(source_id)["code_version"])


def main(source: Path) -> None:
    reader = open_read_only(source)
    runs = [row for row in reader.run_summaries() if row["variant"] == "bidi_ens_td_lambda"
            and row["seed"] == 0 and row["sensing"] == "published"]
    if len(runs) != 1:
        sys.exit(f"error: {source} must hold one bidi_ens_td_lambda seed 0 published run, "
                 f"it has {len(runs)}")
    source_id = runs[0]["run_id"]
    code_version = check_same_run(reader, source_id)
    teams = []
    for generation in GENERATIONS:
        team = reader.db.execute(
            "select seed, move_policies, target_policies from logging_teams "
            "where run_id = ? and generation = ?", [source_id, generation]).fetchone()
        if team is None:
            sys.exit(f"error: {source} stored no logging team of generation {generation}")
        teams.append({"run_id": RUN_ID, "generation": generation, "seed": team[0],
                      "move_policies": base64.b64encode(team[1]).decode(),
                      "target_policies": base64.b64encode(team[2]).decode()})
    document = {
        "about": f"Stored logging teams of run {RUN_ID} (bidi_ens_td_lambda, seed 0, published "
                 "sensing), loaded by `bfc-results rebuild-db --replays`; written by "
                 "docs/results/tools/export_replays.py from a rerun that logged the committed "
                 "scores bit for bit.",
        "rerun": {"command": COMMAND, "code_version": code_version},
        "teams": teams,
    }
    (FOLDER / "published-replays.json").write_text(json.dumps(document, indent=1) + "\n")
    text = io.StringIO()
    text.write(",".join(("run_id", "generation", *COLUMNS)) + "\n")
    for row in reader.generation_rows(source_id):
        text.write(",".join([str(RUN_ID), str(row["generation"]),
                             *(_text(row[column]) for column in COLUMNS)]) + "\n")
    with gzip.GzipFile(FOLDER / "published-run1-generations.csv.gz", "wb", mtime=0) as handle:
        handle.write(text.getvalue().encode())
    print(f"wrote published-replays.json ({len(teams)} teams) and "
          "published-run1-generations.csv.gz")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", type=Path, help="the rerun's database")
    main(parser.parse_args().source)
