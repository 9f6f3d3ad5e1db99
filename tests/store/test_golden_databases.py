"""Golden databases, one per schema version: today's code opens each, migrates it to the latest
version and reads back the same runs and rows; a database newer than the code is refused
untouched.

tests/store/golden_databases/schema_v<N>.sql are text SQL dumps written by
golden_databases/build.py with the code of that version, run from a checkout of its commit:

- schema 1: 8812d43 (the last commit before migration 2),
- schema 2: 9de8613 (the last before migration 3),
- schema 3: ecbb5eb (the last before migration 4),
- schema 4: a4eb80f (the last before migration 5),
- schema 5: today's code (``python tests/store/golden_databases/build.py`` rebuilds it; a test
  below fails when the rebuilt dump differs, e.g. after a new migration: then commit the new
  version's dump and keep the old ones).
"""

from __future__ import annotations

import hashlib
import importlib.util
import sqlite3
from pathlib import Path

import pytest

from bfc.common.errors import StorageError
from bfc.coordinator.run_records import EvaluationRecord, GenerationRecord, RunConfig
from bfc.coordinator.store.reads import open_read_only
from bfc.coordinator.store.redone_rows import GENERATION_COLUMNS
from bfc.coordinator.store.results_store import ResultsStore, open_database, schema_version
from bfc.coordinator.store.run_config import config_from_json

FOLDER = Path(__file__).with_name("golden_databases")
_spec = importlib.util.spec_from_file_location("golden_build", FOLDER / "build.py")
build = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(build)

VERSIONS = sorted(int(path.stem.removeprefix("schema_v")) for path in FOLDER.glob("*.sql"))
LATEST = max(VERSIONS)


def loaded(version: int, folder: Path) -> Path:
    """The golden database of ``version`` as a file (its dump run by sqlite3)."""
    path = folder / f"schema_v{version}.db"
    connection = sqlite3.connect(path)
    connection.executescript((FOLDER / f"schema_v{version}.sql").read_text())
    connection.close()
    return path


def stored_version(path: Path) -> int:
    connection = sqlite3.connect(path)
    try:
        return connection.execute("select max(version) from bfc_migrations").fetchone()[0]
    finally:
        connection.close()


def test_there_is_a_golden_database_for_every_schema_version(tmp_path: Path) -> None:
    db = open_database(tmp_path / "new.db")
    assert VERSIONS == list(range(1, schema_version(db) + 1))
    db.close()


@pytest.mark.parametrize("version", VERSIONS)
def test_each_golden_database_is_of_its_version(version: int, tmp_path: Path) -> None:
    assert stored_version(loaded(version, tmp_path)) == version


@pytest.mark.parametrize("version", VERSIONS)
def test_an_old_database_migrates_and_reads_back_the_same_runs_and_rows(
        version: int, tmp_path: Path) -> None:
    path = loaded(version, tmp_path)
    db = open_database(path)
    assert schema_version(db) == LATEST
    store = ResultsStore(db, build.EXPERIMENT)
    summaries = store.run_summaries()
    assert [(row["variant"], row["seed"], row["generations_planned"], row["generations"],
             row["status"]) for row in summaries] == [
        (variant, seed, generations, stored, status)
        for variant, seed, generations, stored, status, _ in build.RUNS]
    for index, row in enumerate(summaries):
        run_id = row["run_id"]
        variant, seed, generations, stored, status, evaluation = build.RUNS[index]
        assert [tuple(stored_row[name] for name in GENERATION_COLUMNS)
                for stored_row in store.generation_rows(run_id)] == [
            build.row_values(index, generation) for generation in range(stored)]
        config_text, state = store.run_config_and_checkpoint(run_id)
        assert config_from_json(config_text) == RunConfig(variant, seed, 0, generations, 3)
        if status == "completed" and version >= 2:
            assert state is None and store.db.execute(
                "select state from final_states where run_id = ?", [run_id]).fetchone() == (
                build.final_blob(index),)
        else:
            assert state == build.checkpoint_blob(index)
        expected = None if evaluation is None else EvaluationRecord(*evaluation).mean_return
        assert store.evaluation_means().get(run_id) == expected
    assert [(event["kind"], event["detail"], event["worker_id"], event["run_id"])
            for event in reversed(store.events())] == [
        (kind, detail, worker_id, None if index is None else summaries[index]["run_id"])
        for kind, detail, worker_id, index in build.EVENTS]
    first = summaries[0]["run_id"]
    if version >= 3:
        move, target, seed = build.team_arrays(0)
        team = store.logging_team(first, 0)
        assert (team[0] == move).all() and (team[1] == target).all() and team[2] == seed
    else:
        assert store.replay_generations(first) == []
    # the migrated database takes new rows
    running = summaries[1]["run_id"]
    store.add_generation(running, GenerationRecord(*build.row_values(1, 3)), 4)
    store.flush()
    assert len(store.generation_rows(running)) == 4
    db.close()


@pytest.mark.parametrize("version", VERSIONS)
def test_bfc_results_reads_an_old_database_without_migrating_it(version: int,
                                                                tmp_path: Path) -> None:
    path = loaded(version, tmp_path)
    reader = open_read_only(path)
    assert [row["status"] for row in reader.run_summaries()] == [
        status for *_, status, _ in build.RUNS]
    assert len(reader.experiments()) == 1 and len(reader.events()) == len(build.EVENTS)
    reader.close()
    assert stored_version(path) == version


def test_a_database_newer_than_the_code_is_refused_untouched(tmp_path: Path) -> None:
    path = loaded(LATEST, tmp_path)
    connection = sqlite3.connect(path)
    connection.execute("insert into bfc_migrations values (?, 'from a later bfc', 'now')",
                       [LATEST + 1])
    connection.commit()
    connection.close()
    before = hashlib.sha256(path.read_bytes()).hexdigest()
    with pytest.raises(StorageError, match="newer than this bfc"):
        open_database(path)
    assert hashlib.sha256(path.read_bytes()).hexdigest() == before
    assert not path.with_name(path.name + "-wal").exists()


def test_the_newest_golden_database_is_what_the_build_writes_today(tmp_path: Path) -> None:
    path = tmp_path / "rebuilt.db"
    assert build.build(path) == LATEST
    assert build.dump(path) == (FOLDER / f"schema_v{LATEST}.sql").read_text(), (
        "the newest golden database is out of date: python tests/store/golden_databases/"
        "build.py (a new schema version: keep the older dumps, commit the new one)")


@pytest.mark.parametrize("version", VERSIONS)
def test_a_study_reads_back_from_schema_5_and_older_files_have_none(
        version: int, tmp_path: Path) -> None:
    from bfc.coordinator.store.reads import open_read_only

    reader = open_read_only(loaded(version, tmp_path))
    try:
        designs, decisions = reader.study_designs(), reader.decisions()
    finally:
        reader.close()
    if version < 5:
        assert designs == {} and decisions == []
        return
    assert designs == {build.EXPERIMENT: build.STUDY_DESIGN}
    (decision,) = decisions
    assert {key: decision[key] for key in build.STUDY_DECISION} == build.STUDY_DECISION
