"""Rebuild every derived file of docs/results and deploy/examples from the committed data.

    python docs/results/tools/rebuild.py              # write them in place
    python docs/results/tools/rebuild.py --check      # compare with the committed files
    python docs/results/tools/rebuild.py --out DIR    # write them under DIR instead
    python docs/results/tools/rebuild.py --tables-only [--check]   # tables and documents only

First the databases, each by ``bfc-results rebuild-db`` from committed CSVs (DATABASES), in a
scratch directory and under clean file names (``published.db``), so that no page names a
scratch path. Then every output (OUTPUTS) by the real ``bfc-results`` commands run there:
tables (Markdown, JSON), curves (PNG, with the JSON of what they draw from
``curves.curve_data``, the function ``plot_curves`` draws), the replay (GIF and its JSON) and
the report pages. Last the generated blocks of the hand-written documents (DOCUMENTS,
generated_blocks.py): only what lies between their markers is rewritten.

--check compares instead of writing (compare_outputs.py: tables, JSON and documents exactly,
figures and the replay by their JSON, pages by their data), names the committed pages that
name a scratch path or a dirty build, and the prose numbers (``5.09 ± 0.26``) of the documents
that no generated table prints; it exits 1 if anything differs. docs/results/README.md
("Rebuilding these files") says what is generated and what is hand-written.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import compare_outputs  # noqa: E402
import generated_blocks  # noqa: E402

REPOSITORY = Path(__file__).resolve().parents[3]
RESULTS = "docs/results"
EXAMPLES = "deploy/examples"
#: decimals of the figure data: a 1200-pixel-wide figure of scores 0 to 14 draws nothing finer
DECIMALS = 4


@dataclass
class Database:
    """A database rebuilt from committed files by ``bfc-results rebuild-db``."""

    name: str  #: its file name, as pages and replays name it
    runs: str  #: repository paths of the committed files
    scores: str
    evaluations: str
    command: str  #: the experiment's record (the runs' own code versions come from the CSV)
    code_version: str
    host: str
    replays: str | None = None
    only_run: int | None = None  #: only this run of the runs and evaluations CSVs
    study: str | None = None  #: a study's [decide] design (JSON)


SWEEP_HOST = "2-vCPU KVM (this project's machine)"
DATABASES = [
    Database("published.db", f"{RESULTS}/published-runs.csv",
             f"{RESULTS}/published-scores.csv.gz", f"{RESULTS}/published-evaluations.csv",
             "bfc-coordinator start --variant all --runs 10 (Table 1 sweep); trajwise and "
             "trajwise_kalman re-run: --variant trajwise,trajwise_kalman --runs 10",
             "e0bf406 and 13f4647 (sweep), 7421adb (trajwise re-run)", SWEEP_HOST,
             replays=f"{RESULTS}/published-replays.json"),
    Database("corrected.db", f"{RESULTS}/corrected-runs.csv",
             f"{RESULTS}/corrected-scores.csv.gz", f"{RESULTS}/corrected-evaluations.csv",
             "bfc-coordinator start --variant all --runs 10 --sensing corrected (Table 1 "
             "sweep); trajwise and trajwise_kalman re-run: --variant trajwise,trajwise_kalman "
             "--runs 10 --sensing corrected",
             "6cc7444 and 07cdc9a (sweep), 7421adb (trajwise re-run)", SWEEP_HOST),
    # run 1 of the published sweep, with the critic columns its rerun logged (same scores)
    Database("bidi_ens_td_lambda-seed0.db", f"{RESULTS}/published-runs.csv",
             f"{RESULTS}/published-run1-generations.csv.gz",
             f"{RESULTS}/published-evaluations.csv", "", "", "vm",
             replays=f"{RESULTS}/published-replays.json", only_run=1),
    Database("coupling-study.db", f"{EXAMPLES}/coupling-study-runs.csv",
             f"{EXAMPLES}/coupling-study-scores.csv.gz",
             f"{EXAMPLES}/coupling-study-evaluations.csv",
             "bfc-coordinator start --config deploy/examples/coupling-study.toml", "", "vm"),
    Database("population-study.db", f"{EXAMPLES}/population-study-runs.csv",
             f"{EXAMPLES}/population-study-scores.csv.gz",
             f"{EXAMPLES}/population-study-evaluations.csv",
             "bfc-coordinator start --config deploy/examples/population-study.toml", "", "vm"),
    Database("seed-study.db", f"{EXAMPLES}/seed-study-runs.csv",
             f"{EXAMPLES}/seed-study-scores.csv.gz", f"{EXAMPLES}/seed-study-evaluations.csv",
             "bfc-coordinator start --config deploy/examples/seed-study.toml", "", "vm",
             study=f"{EXAMPLES}/seed-study-design.json"),
]


@dataclass
class Output:
    """One derived file: ``path`` in the repository, made by ``command`` in the scratch
    directory (its stdout, or the file it writes with ``--out``)."""

    path: str
    kind: str  #: compare_outputs.COMPARE's key
    command: list[str]
    figure: dict | None = None  #: curves: the database and curve_data's arguments
    tables_only: bool = False  #: made by --tables-only too

    @property
    def name(self) -> str:
        return Path(self.path).name


def _table(prefix: str, folder: str, db: str) -> list[Output]:
    """PREFIX-table in Markdown and JSON."""
    stem = f"{folder}/{prefix}-table"
    return [Output(stem + ".md", "exact", ["table", "--db", db, "--markdown"], tables_only=True),
            Output(stem + ".json", "exact", ["table", "--db", db, "--json"], tables_only=True)]


def _curves(path: str, db: str) -> Output:
    name = Path(path).name
    return Output(path, "figure", ["curves", "--db", db, "--out", name],
                  figure={"db": db, "window": 100, "variants": None, "where": None})


REPLAY = "replay-bidi_ens_td_lambda-seed0-g5900"
OUTPUTS = [
    *_table("published", RESULTS, "published.db"),
    *_table("corrected", RESULTS, "corrected.db"),
    _curves(f"{RESULTS}/published-curves.png", "published.db"),
    _curves(f"{RESULTS}/corrected-curves.png", "corrected.db"),
    Output(f"{RESULTS}/{REPLAY}.json", "exact",
           ["replay", "1", "--generation", "5900", "--db", "published.db", "--out",
            f"{REPLAY}.json"]),
    Output(f"{RESULTS}/{REPLAY}.gif", "replay",
           ["replay", "1", "--generation", "5900", "--db", "published.db", "--out",
            f"{REPLAY}.gif"]),
    Output(f"{RESULTS}/report.html", "page",
           ["report", "--db", "published.db", "--out", "report.html", "--replay",
            f"{REPLAY}.json"]),
    Output(f"{RESULTS}/report-bidi_ens_td_lambda-seed0.html", "page",
           ["report", "--db", "bidi_ens_td_lambda-seed0.db", "--out",
            "report-bidi_ens_td_lambda-seed0.html"]),
    _curves(f"{EXAMPLES}/coupling-study-curves.png", "coupling-study.db"),
    _curves(f"{EXAMPLES}/population-study-curves.png", "population-study.db"),
    Output(f"{EXAMPLES}/population-study.html", "page",
           ["report", "--db", "population-study.db", "--out", "population-study.html"]),
]


@dataclass
class Document:
    """A hand-written document with generated blocks: name -> the command printing it."""

    path: str
    blocks: dict[str, list[str]] = field(default_factory=dict)


_COMPARE = ["compare", "--markdown", "--variant", "bidi_ens_td_lambda", "--baseline-variant",
            "adv_ens_td_lambda"]
DOCUMENTS = [
    Document(f"{RESULTS}/README.md", {
        "published table": ["table", "--db", "published.db", "--markdown"],
        "published: bidi_ens_td_lambda against adv_ens_td_lambda":
            [*_COMPARE, "--db", "published.db"],
        "corrected table": ["table", "--db", "corrected.db", "--markdown"],
        "corrected against published": ["compare", "--db", "corrected.db", "--baseline-db",
                                         "published.db", "--markdown"],
        "corrected: bidi_ens_td_lambda against adv_ens_td_lambda":
            [*_COMPARE, "--db", "corrected.db"],
    }),
    Document(f"{EXAMPLES}/coupling-study.md", {
        "coupling study table": ["table", "--db", "coupling-study.db", "--markdown"],
        "coupling study: bidi_ens_td_lambda against sarsa_td_lambda":
            ["compare", "--db", "coupling-study.db", "--variant", "bidi_ens_td_lambda",
             "--baseline-variant", "sarsa_td_lambda", "--markdown"],
    }),
    Document(f"{EXAMPLES}/population-study.md", {
        "population study table": ["table", "--db", "population-study.db", "--markdown"],
        "population study: population 30 against 50":
            ["compare", "--db", "population-study.db", "--where", "cem.population=30",
             "--baseline-where", "cem.population=50", "--markdown"],
        "population study: bidi_ens_td_lambda against sarsa_td_lambda":
            ["compare", "--db", "population-study.db", "--variant", "bidi_ens_td_lambda",
             "--baseline-variant", "sarsa_td_lambda", "--markdown"],
    }),
    Document(f"{EXAMPLES}/seed-study.md", {
        "seed study decisions": ["table", "--db", "seed-study.db", "--sequences",
                                 "--markdown"],
        "seed study table": ["table", "--db", "seed-study.db", "--markdown"],
        "10-seed sweep, the same rule": [
            "table", "--db", "published.db", "--sequences", "--decide-baseline",
            "bidi_ens_td_lambda", "--rounds", "3,5,7,9,10", "--markdown"],
        "10-seed sweep, all 10 seeds": [
            "table", "--db", "published.db", "--sequences", "--decide-baseline",
            "bidi_ens_td_lambda", "--rounds", "10", "--markdown"],
    }),
    # README.md's results section is prose only: its numbers are checked (--check), not made
    Document("README.md"),
]


def bfc_results(arguments: list[str], scratch: Path) -> str:
    """Run ``bfc-results ARGUMENTS`` in ``scratch``; its stdout (exit 1 on a failure)."""
    done = subprocess.run([sys.executable, "-m", "bfc.coordinator.results.cli", *arguments],
                          cwd=scratch, capture_output=True, text=True)
    if done.returncode != 0:
        sys.exit(f"error: bfc-results {' '.join(arguments)} failed ({done.returncode}):\n"
                 f"{done.stderr.strip()}")
    return done.stdout


def _only_run(source: Path, run_id: int, target: Path) -> Path:
    with open(source, newline="") as handle:
        rows = [row for row in csv.DictReader(handle) if row["run_id"] == str(run_id)]
    with open(target, "w", newline="") as handle:
        writer = csv.DictWriter(handle, list(rows[0]), lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    return target


def build_database(database: Database, scratch: Path) -> None:
    runs, evaluations = REPOSITORY / database.runs, REPOSITORY / database.evaluations
    if database.only_run is not None:
        stem = Path(database.name).stem
        runs = _only_run(runs, database.only_run, scratch / f"{stem}-runs.csv")
        evaluations = _only_run(evaluations, database.only_run,
                                scratch / f"{stem}-evaluations.csv")
    command, code_version = database.command, database.code_version
    if not code_version:  # the runs' own, as the runs CSV stores them
        with open(runs, newline="") as handle:
            code_version = ", ".join(sorted({row["code_version"]
                                             for row in csv.DictReader(handle)}))
    if database.only_run is not None:  # the rerun's record, from the replays file
        rerun = json.loads((REPOSITORY / database.replays).read_text())["rerun"]
        command, code_version = rerun["command"], rerun["code_version"]
    arguments = ["rebuild-db", "--out", database.name, "--runs", str(runs), "--scores",
                 str(REPOSITORY / database.scores), "--evaluations", str(evaluations),
                 "--command", command, "--code-version", code_version, "--host",
                 database.host]
    if database.replays is not None:
        arguments += ["--replays", str(REPOSITORY / database.replays)]
    if database.study is not None:
        arguments += ["--study", str(REPOSITORY / database.study)]
    bfc_results(arguments, scratch)


def curves_json(db: Path, window: int, variants: list[str] | None,
                where: dict | None) -> str:
    """What the curves figure draws, from curves.curve_data (which plot_curves draws): per
    curve its label, generations, mean and band, to DECIMALS decimals (null: no value)."""
    from bfc.coordinator.results import curves
    from bfc.coordinator.store.reads.reader import open_read_only

    def values(array) -> list | None:
        if array is None:
            return None
        return [round(float(v), DECIMALS) if math.isfinite(v) else None for v in array]

    reader = open_read_only(db)
    try:
        drawn, used = curves.curve_data(reader, window, variants, where)
    finally:
        reader.close()
    lines = [json.dumps({"label": curve.label,
                         "generations": [int(g) for g in curve.generations],
                         "mean": values(curve.mean), "low": values(curve.low),
                         "high": values(curve.high)}) for curve in drawn]
    return (f'{{"window": {used}, "decimals": {DECIMALS}, "curves": [\n'
            + ",\n".join(lines) + "\n]}\n")


def make_output(output: Output, scratch: Path) -> list[Path]:
    """Make one output in ``scratch``; the files written (a figure: PNG and JSON)."""
    stdout = bfc_results(output.command, scratch)
    made = scratch / output.name
    if "--out" not in output.command:
        made.write_text(stdout)
    written = [made]
    if output.figure is not None:
        data = compare_outputs.data_path(made)
        compare_outputs.write_data(data, curves_json(
            scratch / output.figure["db"], output.figure["window"], output.figure["variants"],
            output.figure["where"]))
        written.append(data)
    return written


def make_document(document: Document, scratch: Path) -> tuple[str, list[str]]:
    """The document with its blocks rewritten, and every block's text."""
    text = (REPOSITORY / document.path).read_text()
    blocks = {name: bfc_results(command, scratch) for name, command in document.blocks.items()}
    return generated_blocks.replace(text, blocks), list(blocks.values())


def rebuild(scratch: Path, tables_only: bool = False) -> dict[str, Path]:
    """Build everything in ``scratch``: repository path -> the rebuilt file."""
    for database in DATABASES:
        build_database(database, scratch)
    made: dict[str, Path] = {}
    for output in OUTPUTS:
        if tables_only and not output.tables_only:
            continue
        for path in make_output(output, scratch):
            made[str(Path(output.path).with_name(path.name))] = path
    generated = [path.read_text() for key, path in made.items() if key.endswith(".md")]
    for document in DOCUMENTS:
        text, blocks = make_document(document, scratch)
        target = scratch / "documents" / document.path
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(text)
        made[document.path] = target
        generated += blocks
    (scratch / "generated.json").write_text(json.dumps(generated))
    return made


def _kind(path: str) -> str:
    for output in OUTPUTS:
        if output.path == path:
            return output.kind
    return "exact"  # figure data, documents


def check(made: dict[str, Path], scratch: Path, committed: Path = REPOSITORY) -> list[str]:
    """Every difference between the rebuilt files and the committed ones (under
    ``committed``: the repository, or a copy of its files)."""
    found = []
    drawn = {compare_outputs.data_path(Path(o.path)).as_posix() for o in OUTPUTS
             if o.kind in ("figure", "replay")}
    for path, rebuilt in made.items():
        if path in drawn and _kind(path) == "exact":
            continue  # compared with its image
        found += compare_outputs.COMPARE[_kind(path)](committed / path, rebuilt)
    generated = json.loads((scratch / "generated.json").read_text())
    for document in DOCUMENTS:
        text = (committed / document.path).read_text()
        for number in generated_blocks.stale_numbers(_results_part(document.path, text),
                                                      generated):
            found.append(f"{document.path}: the prose number {number!r} is in no generated "
                         "table (fix it by hand)")
    return [line.replace(f"{committed}/", "") for line in found]


def _results_part(path: str, text: str) -> str:
    """The part of a document whose numbers come from the tables: README.md's "Table 1,
    reproduced" section, all of the others."""
    if path != "README.md":
        return text
    start = text.index("## Table 1, reproduced")
    end = text.find("\n## ", start + 1)
    return text[start:end if end >= 0 else None]


def write(made: dict[str, Path], destination: Path) -> None:
    for path, rebuilt in made.items():
        target = destination / path
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(rebuilt, target)


def main() -> None:
    parser = argparse.ArgumentParser(
        description="Rebuild docs/results and deploy/examples from the committed data.")
    parser.add_argument("--check", action="store_true",
                        help="compare with the committed files; write nothing; exit 1 if any "
                             "differs")
    parser.add_argument("--out", type=Path, metavar="DIR",
                        help="write under DIR (same relative paths), not in the repository")
    parser.add_argument("--tables-only", action="store_true",
                        help="the databases, tables and documents only (fast)")
    arguments = parser.parse_args()
    if arguments.check and arguments.out is not None:
        parser.error("--check and --out exclude each other; choose one")
    with tempfile.TemporaryDirectory(prefix="bfc-rebuild-") as directory:
        scratch = Path(directory)
        made = rebuild(scratch, arguments.tables_only)
        if arguments.check:
            found = check(made, scratch)
            for line in found:
                print(line)
            print(f"{len(made)} files rebuilt, {len(found)} differences")
            sys.exit(1 if found else 0)
        write(made, arguments.out or REPOSITORY)
        print(f"wrote {len(made)} files under {arguments.out or REPOSITORY}")


if __name__ == "__main__":
    main()
