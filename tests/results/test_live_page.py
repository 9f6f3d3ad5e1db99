"""The live page is live: a real ``bfc-results serve`` process on a database that does not
exist yet waits for it, then serves ``/data.json`` whose table is ``bfc-results table --json``'s
on the same database, and follows new rows; the static page embeds the same data.

The database is the hand-made one of test_table_and_curves.make_database (known scores), made
while the server runs, and written to again by a ResultsStore (the coordinator's writer).
"""

from __future__ import annotations

import json
import math
import platform
import re
import subprocess
import sys
import urllib.request
from pathlib import Path
from typing import Any

import pytest

from bfc.coordinator.results import page_data
from bfc.coordinator.run_records import GenerationRecord
from bfc.coordinator.store.results_store import ResultsStore, open_database
from tests.results.test_table_and_curves import make_database
from tests.support.processes import environment, free_port, wait_for

pytestmark = pytest.mark.integration
RESULTS = [sys.executable, "-m", "bfc.coordinator.results.cli"]


def fetch(url: str) -> bytes:
    with urllib.request.urlopen(url, timeout=10) as answer:
        return answer.read()


def fetch_json(url: str) -> Any:
    return json.loads(fetch(url))


def answers(url: str) -> bool:
    try:
        fetch(url)
    except OSError:
        return False
    return True


def table_json(db: Path, *arguments: str) -> list[dict[str, Any]]:
    """``bfc-results table --json`` on ``db``, as a process of its own."""
    done = subprocess.run([*RESULTS, "table", "--db", str(db), "--json", *arguments],
                          capture_output=True, text=True, timeout=120, env=environment())
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def embedded_data(html: str) -> dict[str, Any]:
    """The page data a page carries (``<script id=page-data type=application/json>``)."""
    found = re.search(r'<script id=page-data type="application/json">(.*?)</script>', html,
                      re.S)
    assert found, "the page embeds no page data"
    return json.loads(found.group(1))


def converged(rows: list[dict[str, Any]], label: str) -> float:
    [row] = [row for row in rows if row["label"] == label]
    return row["converged_mean"]


def add_generation(path: Path, run_id: int, generation: int, score: float) -> None:
    """One more generations row for ``run_id``, committed as the coordinator does."""
    database = open_database(path)
    try:
        writer = ResultsStore(database, "etest")
        writer.add_generation(run_id, GenerationRecord(generation, score, None, 0.0, 0.0, 0.0,
                                                       0.0, None, None, 0.0), generation + 1)
        writer.flush()
    finally:
        database.close()


@pytest.fixture
def server(tmp_path: Path):
    """``bfc-results serve`` on ``tmp_path/sweep.db``, which does not exist yet: (its URL,
    the database path)."""
    db = tmp_path / "sweep.db"
    port = free_port()
    process = subprocess.Popen(
        [*RESULTS, "serve", "--db", str(db), "--port", str(port), "--rebuild-seconds", "1",
         "--refresh-seconds", "0.5"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=environment(), text=True)
    url = f"http://127.0.0.1:{port}/"
    try:
        assert wait_for(lambda: answers(url), 60, interval=0.1), "the server never answered"
        yield url, db
    finally:
        process.terminate()
        process.wait(timeout=10)


def test_serve_waits_for_the_database_then_follows_its_rows(server, tmp_path: Path) -> None:
    url, db = server
    assert not db.exists()
    waiting = "waiting for sweep.db: start the sweep with bfc-coordinator start --db sweep.db"
    page = fetch(url).decode()
    assert waiting in page
    assert str(tmp_path) not in page  # the database by its file name only
    assert fetch_json(url + "progress.json")["waiting"] == waiting
    before = fetch_json(url + "data.json")
    assert before["table"] == [] and before["waiting"] == waiting

    make_database(db)  # the sweep starts: three completed runs of known scores
    assert wait_for(lambda: fetch_json(url + "data.json")["table"], 30, interval=0.2), (
        "the page never turned into the report")
    first = fetch_json(url + "data.json")
    assert first["table"] == table_json(db) == table_json(db, "--include-unfinished")
    assert converged(first["table"], "no_critic") == 0.5  # 10 generations of 0.5
    assert converged(first["table"], "stepwise") == 3.0  # runs of 2.0 and 4.0
    assert set(first["fragments"]) == {"table", "curves", "decisions", "variants",
                                       "comparisons", "provenance"}
    assert first["fragments"]["decisions"] == "" and first["decisions"] == {}  # no study
    assert 'id=results-table' in first["fragments"]["table"]
    progress = fetch_json(url + "progress.json")
    assert progress["waiting"] is None and progress["data_version"] == first["version"]
    assert progress["current"] is True  # the box and the table: the same moment

    add_generation(db, 3, 10, 7.0)  # no_critic: (10 x 0.5 + 7) / 11 = 12 / 11
    assert wait_for(lambda: fetch_json(url + "data.json")["version"] != first["version"], 30,
                    interval=0.2), "data.json never changed"
    second = fetch_json(url + "data.json")
    assert math.isclose(converged(second["table"], "no_critic"), 12 / 11, rel_tol=1e-12)
    assert second["table"] == table_json(db)
    assert second["as_of"] > first["as_of"]
    assert "1.09" in second["fragments"]["table"]  # the number the page shows, rounded

    # the served page and the static page carry the same data
    served = embedded_data(fetch(url).decode())
    assert served["table"] == second["table"] and served["version"] == second["version"]
    out = tmp_path / "report.html"
    done = subprocess.run([*RESULTS, "report", "--db", str(db), "--out", str(out)],
                          capture_output=True, text=True, timeout=120, env=environment())
    assert done.returncode == 0, done.stderr
    html = out.read_text()
    static = embedded_data(html)
    assert static["table"] == second["table"] == table_json(db)
    assert static["comparisons"] == second["comparisons"]
    assert static["database"] == "sweep.db" and "fragments" not in static
    assert static["version"] == page_data.version(static)


def test_no_page_names_a_scratch_path_or_the_builder(server, tmp_path: Path) -> None:
    url, db = server
    make_database(db)
    assert wait_for(lambda: fetch_json(url + "data.json")["table"], 30, interval=0.2)
    out = tmp_path / "report.html"
    subprocess.run([*RESULTS, "report", "--db", str(db), "--out", str(out)], check=True,
                   capture_output=True, timeout=120, env=environment())
    node = platform.node()
    for page in (fetch(url).decode(), out.read_text(), fetch(url + "data.json").decode()):
        assert str(tmp_path) not in page and "sweep.db" in page
        assert platform.platform() not in page
        assert len(node) < 4 or node not in page
        assert "location.reload" not in page
    assert "code version <code>0</code>" in out.read_text()  # the experiment's, as stored


def test_serve_refuses_a_file_that_is_not_a_bfc_database(tmp_path: Path) -> None:
    bad = tmp_path / "notes.db"
    bad.write_text("not a database\n")
    done = subprocess.run([*RESULTS, "serve", "--db", str(bad), "--port", str(free_port())],
                          capture_output=True, text=True, timeout=60, env=environment())
    assert done.returncode == 2
    assert done.stderr.startswith("error: ") and len(done.stderr.strip().splitlines()) == 1


def test_the_page_data_is_json_of_the_page(tmp_path: Path) -> None:
    from bfc.coordinator.results import report, report_html
    from bfc.coordinator.store.reads import open_read_only

    path = tmp_path / "known.db"
    make_database(path)
    page = report.gather(open_read_only(path))
    page["table"][0]["converged_mean"] = float("inf")  # JSON has no inf: null
    data = page_data.page_data(page, report_html.fragments(page))
    assert data["table"][0]["converged_mean"] is None
    assert data["curves"] == (page.get("curves") or [])
    text = page_data.script_text({**data, "label": "</script><!--"})
    assert "</" not in text and json.loads(text)["label"] == "</script><!--"
    changed = page_data.page_data({**page, "comparisons": []}, report_html.fragments(page))
    assert changed["version"] != data["version"]
    assert page_data.page_data(page, report_html.fragments(page))["version"] == data["version"]


def test_progress_rows_name_their_arm() -> None:
    """The live page's run table tells apart two runs of one seed in a grid (issue 21)."""
    from bfc.coordinator.results.serve import with_arm_labels

    def config(population: int) -> str:
        return json.dumps({"parameters": {"cem": {"population": population,
                                                  "reinserted": 3 * population // 4}}})

    runs = [{"run_id": run_id, "variant": "bidi_ens_td_lambda", "seed": 0,
             "sensing": "published", "generations": 800} for run_id in (1, 11)]
    with_arm_labels(runs, {1: config(30), 11: config(50)})
    assert [run["label"] for run in runs] == [
        "bidi_ens_td_lambda population=30 reinserted=22",
        "bidi_ens_td_lambda population=50 reinserted=37"]
    same = [{**run, "label": None} for run in runs]
    with_arm_labels(same, {1: config(50), 11: config(50)})
    assert [run["label"] for run in same] == ["bidi_ens_td_lambda"] * 2
