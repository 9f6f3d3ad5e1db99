"""A damaged results database is refused before anything is computed into it:
``bfc-coordinator start`` on an existing file and ``resume`` run SQLite's quick_check first,
and say in one line what is wrong and how to recover (store/health.py). The file is left
byte for byte as it was, with no -wal or -shm beside it. In-process (typer's CliRunner)."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
from typer.testing import CliRunner

from bfc.coordinator.app.commands import app
from bfc.coordinator.run_records import GenerationRecord, RunConfig
from bfc.coordinator.store import health
from bfc.coordinator.store.results_store import ResultsStore, open_database
from tests.support.processes import free_port

PAGE = 4096  # SQLite's default page size, the store's


def make_database(path: Path, generations: int = 1500) -> Path:
    """A results database of the store's schema: one interrupted run with its rows, so that
    ``resume`` would continue it (about 40 pages)."""
    db = open_database(path)
    store = ResultsStore(db, "ehealth")
    store.create_experiment("test", "0", "host")
    [run_id] = store.create_runs([(RunConfig("no_critic", 0, 0, generations), "published")],
                                 "0")
    for generation in range(generations):
        store.add_generation(run_id, GenerationRecord(
            generation, 1.0 + generation, 0.5, 1.5, 2.5, 0.5, 0.5, None, None, 0.01),
            generation + 1)
    store.set_status(run_id, "interrupted")
    store.flush()
    db.close()
    return path


def damage(path: Path) -> None:
    """Overwrite the header of a page in the middle of the file (a b-tree page of rows)."""
    data = bytearray(path.read_bytes())
    middle = len(data) // PAGE // 2 * PAGE
    data[middle:middle + 12] = b"\xa5" * 12
    path.write_bytes(bytes(data))


@pytest.fixture()
def damaged(tmp_path: Path) -> Path:
    path = make_database(tmp_path / "damaged.db")
    damage(path)
    return path


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def coordinator(*arguments: str):
    listen = ["--listen", f"tcp/127.0.0.1:{free_port()}", "--quiet"]
    return CliRunner().invoke(app, [*arguments, *listen])


def one_error_line(result) -> str:
    assert result.exit_code == 2, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit)
    [line] = result.stderr.splitlines()
    assert line.startswith("error: "), line
    return line


def test_a_sound_new_or_empty_file_passes_the_check(tmp_path: Path) -> None:
    health.check_file(make_database(tmp_path / "sound.db"))
    health.check_file(tmp_path / "missing.db")
    (tmp_path / "empty.db").write_bytes(b"")
    health.check_file(tmp_path / "empty.db")
    assert not (tmp_path / "missing.db").exists()


def test_quick_check_finds_a_damaged_page_and_says_how_to_recover(damaged: Path) -> None:
    with pytest.raises(health.DatabaseDamagedError) as caught:
        health.check_file(damaged)
    message = str(caught.value)
    assert "\n" not in message and message.startswith(f"{damaged} is damaged (SQLite: ")
    assert f"sqlite3 {damaged} .recover > recovered.sql" in message and "backup" in message


@pytest.mark.parametrize("command", ["start", "resume"])
def test_start_and_resume_refuse_a_damaged_file_and_leave_it_as_it_was(
        damaged: Path, command: str) -> None:
    before = digest(damaged)
    options = ["--variant", "no_critic", "--generations", "1500"] if command == "start" else []
    line = one_error_line(coordinator(command, "--db", str(damaged), *options))
    assert f"{damaged} is damaged" in line and ".recover" in line, line
    assert digest(damaged) == before
    assert sorted(path.name for path in damaged.parent.iterdir()) == ["damaged.db"]


@pytest.mark.parametrize("command", ["start", "resume"])
def test_start_and_resume_refuse_a_file_that_is_not_sqlite(tmp_path: Path, command: str
                                                           ) -> None:
    path = tmp_path / "notes.db"
    path.write_bytes(b"my lab notes, not a database\n" * 300)
    before = digest(path)
    options = ["--variant", "no_critic"] if command == "start" else []
    line = one_error_line(coordinator(command, "--db", str(path), *options))
    assert f"{path} is not an SQLite database" in line, line
    assert digest(path) == before
    assert sorted(file.name for file in tmp_path.iterdir()) == ["notes.db"]

