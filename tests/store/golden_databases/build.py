"""Build a golden results database with the bfc on ``sys.path`` and write it as a text SQL dump.

    python tests/store/golden_databases/build.py            # the newest: schema_v<N>.sql here
    python tests/store/golden_databases/build.py OUT.sql    # elsewhere

It writes :data:`EXPERIMENT`'s runs, rows, events, checkpoints, evaluations and (from the
versions that have them) final states and logging teams through that bfc's own ResultsStore,
on a fixed clock, so the dump is the same each time. The same file built every older
schema_v<N>.sql, run from a checkout of the commit of that version
(tests/store/test_golden_databases.py says which); it only uses what each version's store
offers. The blobs are short stand-ins, not real run states (a checkpoint is about 1 MB).
test_golden_databases.py reads the content back from :data:`RUNS` and :data:`EVENTS`.
"""

from __future__ import annotations

import inspect
import sqlite3
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

EXPERIMENT = "egolden"
FIXED_CLOCK = 1798761600.0  #: 2027-01-01T00:00:00Z: every stamp the build writes
#: (variant, seed, generations, rows stored, status, evaluation (episodes, mean, sd) or None)
RUNS = [
    ("no_critic", 1, 4, 4, "completed", (3, 12.5, 0.75)),
    ("stepwise", 2, 6, 3, "running", None),
    ("bidi_ens_td_lambda", 3, 6, 2, "failed", None),
]
#: (from schema 5) the experiment's [decide] design and one round it evaluated
STUDY_DESIGN = {"alpha": 0.05, "min_effect": 0.0, "effect_size": 1.0, "start_seeds": 3,
                "add_seeds": 2, "max_seeds": 10, "first_seed": 0, "baseline": "stepwise"}
STUDY_DECISION = {"arm": "no_critic", "baseline": "stepwise", "seeds": 5, "mean": -1.25,
                  "lower": -2.5, "upper": -0.125, "state": "below"}
#: (kind, detail, worker id, index of the run in RUNS or None)
EVENTS = [
    ("worker_joined", "w1 (2 threads)", "w1", None),
    ("batch_requeued", "deadline passed", "w1", 1),
    ("run_failed", "step 3: ValueError('a test failure')", None, 2),
]


def row_values(run_index: int, generation: int) -> tuple:
    """The generations row (GenerationRecord's fields) of ``generation`` of RUNS[run_index]:
    plain binary fractions, so text and back loses nothing."""
    base = 10.0 * (run_index + 1) + generation
    critic = None if run_index == 0 else base / 4
    return (generation, base, None if run_index != 2 else 0.5, base / 2, base + 0.25,
            base - 1.0, base + 1.0, critic, None if critic is None else 0.0625, 0.125)


def checkpoint_blob(run_index: int) -> bytes:
    return f"checkpoint of run {run_index} (a stand-in)".encode()


def final_blob(run_index: int) -> bytes:
    return f"final state of run {run_index} (a stand-in)".encode()


def team_arrays(run_index: int):
    import numpy as np

    move = np.full((4, 80, 5), 0.25 + run_index, np.float32)
    target = np.full((4, 80, 4), 0.5 + run_index, np.float32)
    return move, target, 12345678901234567890 + run_index


@contextmanager
def fixed_clock() -> Iterator[None]:
    """time.time and time.gmtime say FIXED_CLOCK meanwhile (every bfc version stamps rows
    with them)."""
    real_time, real_gmtime = time.time, time.gmtime
    time.time = lambda: FIXED_CLOCK
    time.gmtime = lambda seconds=None: real_gmtime(FIXED_CLOCK if seconds is None else seconds)
    try:
        yield
    finally:
        time.time, time.gmtime = real_time, real_gmtime


def build(path: Path) -> int:
    """The golden database at ``path`` (a new file); returns its schema version."""
    with fixed_clock():
        return _build(path)


def _build(path: Path) -> int:
    try:
        from bfc.coordinator import run_records as records
    except ImportError:  # the code of schema versions 1-4 named the module `records`
        from bfc.coordinator import records
    from bfc.coordinator.store import results_store

    db = results_store.open_database(path)
    store = results_store.ResultsStore(db, EXPERIMENT)
    options = inspect.signature(store.create_experiment).parameters
    if "environment" in options:
        store.create_experiment("bfc-coordinator start golden", "golden", "golden-host",
                                environment={"python": "3.x", "machine": "golden"})
    else:
        store.create_experiment("bfc-coordinator start golden", "golden", "golden-host")
    configs = [(records.RunConfig(variant, seed, 0, generations, 3), "published")
               for variant, seed, generations, _, _, _ in RUNS]
    run_ids = store.create_runs(configs, "golden")
    for index, (run_id, (_, _, generations, stored, status, evaluation)) in enumerate(
            zip(run_ids, RUNS, strict=True)):
        for generation in range(stored):
            store.add_generation(run_id, records.GenerationRecord(*row_values(index, generation)),
                                 generation + 1)
        if index == 0 and hasattr(store, "add_logging_team"):
            store.add_logging_team(run_id, 0, *team_arrays(index))
        if evaluation is not None:
            store.add_evaluation(run_id, records.EvaluationRecord(*evaluation))
        if status == "completed" and hasattr(store, "add_final_state"):
            store.add_final_state(run_id, generations + 1, final_blob(index))
        else:
            store.add_checkpoint(run_id, stored + 1, checkpoint_blob(index))
        store.set_status(run_id, status)
    for kind, detail, worker_id, run_index in EVENTS:
        store.add_event(kind, detail, worker_id=worker_id,
                        run_id=None if run_index is None else run_ids[run_index])
    store.flush()
    try:  # schema 5: a study that decides its seeds, its design and one evaluated round
        from bfc.coordinator.store import study_records
    except ImportError:
        study_records = None
    if study_records is not None:
        study_records.save_design(store, STUDY_DESIGN)
        study_records.add_decisions(store, [STUDY_DECISION])
    version = results_store.schema_version(db)
    db.close()
    return version


def dump(path: Path) -> str:
    connection = sqlite3.connect(path)
    try:
        return "\n".join(connection.iterdump()) + "\n"
    finally:
        connection.close()


def main(argv: list[str]) -> int:
    with tempfile.TemporaryDirectory(prefix="bfc-golden-") as folder:
        path = Path(folder) / "golden.db"
        version = build(path)
        out = Path(argv[0]) if argv else Path(__file__).with_name(f"schema_v{version}.sql")
        out.write_text(dump(path))
    print(f"schema {version}: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
