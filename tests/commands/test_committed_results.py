"""The committed results cannot go stale (issue 21): docs/results/tools/rebuild.py rebuilds
every derived file of docs/results and deploy/examples from the committed data, and the
rebuilt files must equal the committed ones: tables, JSON and documents exactly, figures and
the replay by the JSON of what they draw, pages by their data (compare_outputs.py).

The full rebuild (curves, pages, the replay GIF) takes minutes on 2 shared cores, so it is
slow; the fast tests rebuild the databases, tables and documents only. Each comparison is
shown to fail on a tree of files equal to the rebuilt ones with one number changed.
"""

from __future__ import annotations

import base64
import importlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPOSITORY = Path(__file__).resolve().parents[2]
TOOLS = REPOSITORY / "docs" / "results" / "tools"
sys.path.insert(0, str(TOOLS))
rebuild = importlib.import_module("rebuild")
compare_outputs = importlib.import_module("compare_outputs")
generated_blocks = importlib.import_module("generated_blocks")

#: every test runs bfc-results as a process (rebuild.py does), or reads what one wrote
pytestmark = pytest.mark.integration


def _build(tmp_path_factory, tables_only: bool):
    scratch = tmp_path_factory.mktemp("rebuild")
    return rebuild.rebuild(scratch, tables_only), scratch


@pytest.fixture(scope="module")
def tables(tmp_path_factory):
    return _build(tmp_path_factory, True)


@pytest.fixture(scope="module")
def everything(tmp_path_factory):
    return _build(tmp_path_factory, False)


def _committed_copy(made: dict[str, Path], root: Path) -> Path:
    """A tree of files equal to the rebuilt ones, as if they were committed, to change one
    number in it: the check must then name that file, and only it."""
    for path, rebuilt in made.items():
        (root / path).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(rebuilt, root / path)
    return root


def _change(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text, f"{old!r} is not in {path}"
    path.write_text(text.replace(old, new, 1))


def test_tables_and_documents_rebuild_to_the_committed_ones(tables):
    made, scratch = tables
    assert {"docs/results/published-table.md", "docs/results/corrected-table.json",
            "docs/results/README.md", "deploy/examples/coupling-study.md"} <= set(made)
    assert rebuild.check(made, scratch) == []


def test_a_changed_committed_number_fails_the_check(tables, tmp_path):
    made, scratch = tables
    committed = _committed_copy(made, tmp_path)
    assert rebuild.check(made, scratch, committed) == []  # the copy is faithful
    table = committed / "docs/results/published-table.md"
    _change(table, "| `bidi_ens_td_lambda` | Bidirectional Ensemble TD(lambda) | published | "
                   "6000 | 10 | 5.09", "| `bidi_ens_td_lambda` | Bidirectional Ensemble "
                   "TD(lambda) | published | 6000 | 10 | 5.10")
    found = rebuild.check(made, scratch, committed)
    assert len(found) == 1 and "published-table.md: line 3 differs" in found[0]
    shutil.copyfile(made["docs/results/published-table.md"], table)
    # a number of a generated block of the README, and a prose number no table prints
    readme = committed / "docs/results/README.md"
    _change(readme, "| 10 | 5.47 | 6.55 |", "| 10 | 5.47 | 6.56 |")
    _change(readme, "beats the Advantage critic by 1.37 ± 0.53", "beats the Advantage critic "
                    "by 1.37 ± 0.46")
    found = rebuild.check(made, scratch, committed)
    assert any(line.startswith("docs/results/README.md: line ") for line in found), found
    assert "docs/results/README.md: the prose number '1.37 ± 0.46' is in no generated " \
           "table (fix it by hand)" in found


def test_the_rebuilt_replay_is_the_stored_episode_of_generation_5900(tables):
    """published-replays.json restores run 1's logging team of generation 5900: re-stepped,
    it scores the logged score of that generation (4, published-scores.csv.gz) from the
    episode seed the committed page shows."""
    _, scratch = tables
    rebuild.bfc_results(["replay", "1", "--generation", "5900", "--db", "published.db",
                         "--out", "g5900.json"], scratch)
    replay = json.loads((scratch / "g5900.json").read_text())
    assert replay["stored_score"] == 4.0 and replay["episode"]["score"] == 4
    assert replay["episode"]["seed"] == "7465547489317116270"
    assert replay["database"] == "published.db"


def test_rebuild_db_refuses_a_damaged_replays_file(tmp_path):
    runs = REPOSITORY / "docs/results/published-runs.csv"
    replays = json.loads((REPOSITORY / "docs/results/published-replays.json").read_text())
    move = base64.b64decode(replays["teams"][0]["move_policies"])
    replays["teams"][0]["move_policies"] = base64.b64encode(move[:-6]).decode()
    (tmp_path / "bad.json").write_text(json.dumps(replays))
    scores = tmp_path / "scores.csv"
    scores.write_text("run_id,generation,score\n1,5900,4\n1,5999,3\n")
    done = subprocess.run(
        [sys.executable, "-m", "bfc.coordinator.results.cli", "rebuild-db", "--out",
         str(tmp_path / "x.db"), "--runs", str(runs), "--scores", str(scores), "--replays",
         str(tmp_path / "bad.json")], capture_output=True, text=True)
    assert done.returncode == 2
    assert done.stderr.startswith("error: cannot read the replays file ")
    assert "move_policies has 6394 bytes, expected 6400" in done.stderr


def test_generated_blocks_are_rewritten_between_their_markers_only():
    start = generated_blocks.START.format(name="t")
    text = f"prose 1.00 ± 0.10\n{start}\nold\n{generated_blocks.END}\ntail\n"
    assert generated_blocks.replace(text, {"t": "new 2.00 ± 0.20"}) == (
        f"prose 1.00 ± 0.10\n{start}\nnew 2.00 ± 0.20\n{generated_blocks.END}\ntail\n")
    assert generated_blocks.prose_numbers(text) == ["1.00 ± 0.10"]
    assert generated_blocks.stale_numbers(text, ["| −1.00 ± 0.10 |"]) == []
    assert generated_blocks.stale_numbers(text, ["| 1.00 ± 0.11 |"]) == ["1.00 ± 0.10"]
    with pytest.raises(generated_blocks.BlockError, match="no markers"):
        generated_blocks.replace("no blocks\n", {"t": "x"})


@pytest.mark.slow
def test_everything_rebuilds_to_the_committed_files(everything):
    made, scratch = everything
    assert {"docs/results/published-curves.json.gz", "docs/results/report.html",
            "docs/results/replay-bidi_ens_td_lambda-seed0-g5900.gif",
            "deploy/examples/coupling-study-curves.json.gz"} <= set(made)
    assert rebuild.check(made, scratch) == []


@pytest.mark.slow
def test_rebuilt_pages_name_no_scratch_path_and_no_dirty_build(everything):
    made, scratch = everything
    for page, database in (("report.html", "published.db"),
                           ("report-bidi_ens_td_lambda-seed0.html",
                            "bidi_ens_td_lambda-seed0.db")):
        rebuilt = made[f"docs/results/{page}"]
        assert compare_outputs.leaks(rebuilt) == []
        text = rebuilt.read_text()
        assert database in text and str(scratch) not in text


@pytest.mark.slow
def test_a_changed_figure_point_or_page_cell_fails_the_check(everything, tmp_path):
    made, scratch = everything
    committed = _committed_copy(made, tmp_path)
    assert rebuild.check(made, scratch, committed) == []
    figure = committed / "docs/results/published-curves.json.gz"
    lines = compare_outputs.read_data(figure).decode().splitlines()
    curve = json.loads(lines[1].rstrip(","))
    curve["mean"][-1] = round(curve["mean"][-1] + 0.0001, 4)
    lines[1] = json.dumps(curve) + ","
    compare_outputs.write_data(figure, "\n".join(lines) + "\n")
    found = rebuild.check(made, scratch, committed)
    assert len(found) == 1 and "published-curves.json.gz: line 2 differs" in found[0]
    shutil.copyfile(made["docs/results/published-curves.json.gz"], figure)
    page = committed / "docs/results/report-bidi_ens_td_lambda-seed0.html"
    _change(page, "<td>4.496</td>", "<td>4.497</td>")  # run 1's converged score
    found = rebuild.check(made, scratch, committed)
    assert len(found) == 1 and "report-bidi_ens_td_lambda-seed0.html: .tables[1]" in found[0]
    shutil.copyfile(made["docs/results/report-bidi_ens_td_lambda-seed0.html"], page)
    _change(page, '"label": "generation 5900, the best of the 2 stored"',
            '"label": "generation 5901, the best of the 2 stored"')
    found = rebuild.check(made, scratch, committed)
    assert len(found) == 1 and ".replays[0].label" in found[0], found


def test_committed_pages_name_no_scratch_path_and_no_dirty_build():
    pages = sorted((REPOSITORY / "docs/results").glob("*.html"))
    assert len(pages) == 2
    assert [leak for page in pages for leak in compare_outputs.leaks(page)] == []


def _scores_by_run(prefix: Path) -> dict[tuple[str, int], list[str]]:
    """(variant, seed) -> every logged score of that run, as committed text, in order."""
    import csv
    import gzip

    with open(f"{prefix}-runs.csv", newline="") as handle:
        runs = {row["run_id"]: (row["variant"], int(row["seed"]))
                for row in csv.DictReader(handle)}
    scores: dict[tuple[str, int], list[tuple[int, str]]] = {}
    with gzip.open(f"{prefix}-scores.csv.gz", "rt", newline="") as handle:
        for row in csv.DictReader(handle):
            scores.setdefault(runs[row["run_id"]], []).append(
                (int(row["generation"]), row["score"]))
    return {key: [score for _, score in sorted(rows)] for key, rows in scores.items()}


def test_the_seed_study_ran_the_committed_sweeps_runs_bit_for_bit():
    """Each run of the study that decided its seeds (deploy/examples/seed-study.*) equals the
    10-seed sweep's run of the same variant and seed, every logged score: a study of the
    same configuration makes the same runs, it only makes fewer of them."""
    root = Path(__file__).resolve().parents[2]
    study = _scores_by_run(root / "deploy/examples/seed-study")
    sweep = _scores_by_run(root / "docs/results/published")
    assert study and set(study) <= set(sweep)
    for key, scores in study.items():
        assert len(scores) == 6000 and scores == sweep[key], key
