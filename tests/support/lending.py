"""The first coordinator's lending side over one stored run, on a real SQLite file, for the
tests that drive it with plain messages (no Zenoh, no processes)."""

from __future__ import annotations

from pathlib import Path

from bfc.coordinator.run_records import RunConfig
from bfc.coordinator.service.run_lending import LendingSource, RunLending
from bfc.coordinator.service.span_checks import SpanPolicy
from bfc.coordinator.store.results_store import ResultsStore, open_database


def lending_over_one_run(tmp_path: Path, experiment: str, config: RunConfig) -> RunLending:
    """RunLending of ``experiment`` with one run of ``config`` in its queue; no span is
    checked (SpanPolicy(0, 0.0)), so what is undone is undone without a verdict."""
    store = ResultsStore(open_database(tmp_path / "results.db"), experiment)
    store.create_experiment("test", "0", "host")
    run_ids = store.create_runs([(config, "published")], "0")
    store.flush()
    return RunLending(experiment, LendingSource(store, run_ids), store, SpanPolicy(0, 0.0))
