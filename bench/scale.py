"""Scale-out figures (docs/design.md §6): more coordinator processes, and what the first one
absorbs.

- :func:`procs_pair`: the same sweep served by ``--procs 1`` and by ``--procs 2``, in turn,
  each as a real ``bfc-coordinator start`` (bench/processes.py): generations/s over the
  serving window and cores used (CPU of the process tree from ``wait4`` over the wall time).
  The rows of the two databases must be identical, or the section fails. Cores used are
  given start to exit (``wait4``) and over the serving window (first row to exit, /proc).
- :func:`absorb`: the first coordinator's cost per stored row: ``run_report`` messages of
  100 rows each (real encoding) decoded and applied by the real ``RunLending`` into a real
  ResultsStore on a temp file, flushed every 0.5 s worth of rows as the loop does, on one
  thread without Zenoh. Rows/s is what one first coordinator can take in.
- :func:`wire_bytes`: bytes per generation on the wire between a joined process and the first
  (a report's bytes per row) and a lease message with a combined-ensemble checkpoint.
"""

from __future__ import annotations

import sqlite3
import tempfile
import time
from pathlib import Path

from bench.processes import ensure_warm, run_coordinator


def _rows(db: Path) -> list[tuple]:
    with sqlite3.connect(db) as connection:
        return connection.execute(
            "select runs.variant, runs.seed, g.generation, g.score, g.mean_fitness, "
            "g.critic_f from generations g join runs on runs.id = g.run_id order by 1, 2, 3"
        ).fetchall()


def procs_pair(variants: list[str], runs: int, generations: int,
               initial_digest: str) -> dict[str, object]:
    cache = ensure_warm(variants, initial_digest)
    results: dict[str, object] = {"variants": variants, "runs": runs * len(variants),
                                  "generations_per_run": generations, "cache": cache}
    rows = {}
    for procs in (1, 2):
        with tempfile.TemporaryDirectory(prefix=f"bfc-bench-procs{procs}-") as folder:
            measured = run_coordinator(
                ["--variant", ",".join(variants), "--runs", str(runs),
                 "--generations", str(generations), "--procs", str(procs)], Path(folder))
            rows[procs] = _rows(Path(folder) / "results.db")
        total = int(measured["generation_rows"])
        wall = measured["wall_start_to_exit_s"]
        results[f"procs{procs}"] = {
            "generations_per_s": total / measured["serving_window_s"],
            "generations_per_s_start_to_exit": total / wall,
            "cores_used": measured["cpu_total_wait4_s"] / wall,
            # first row to exit: the coordinator's CPU and its children's (the joined
            # processes), sampled from /proc, over the serving window
            "serving_cores_used": (measured.get("serving_coordinator_cores_used", 0.0)
                                   + measured.get("serving_workers_cores_used", 0.0)),
            "wall_s": wall,
            "generation_rows": total,
        }
    if rows[1] != rows[2]:
        raise AssertionError("--procs 2 stored other rows than --procs 1")
    results["identical_rows"] = True
    results["speed_up"] = (results["procs2"]["generations_per_s"]
                           / results["procs1"]["generations_per_s"])
    return results


def _report_payloads(runs: int, rows_per_report: int, reports: int) -> list[bytes]:
    from bfc.common import run_protocol as rp

    payloads = []
    for index in range(reports):
        run_id = 1 + index % runs
        first = (index // runs) * rows_per_report
        rows = [[first + k, 2.0, 0.625, 1.5, 3.0, 1.25, 4.0, 1.75, 0.0625, 0.002]
                for k in range(rows_per_report)]
        payloads.append(rp.encode_run_rows("ebench", "m1", 100.0, [rp.RunRows(
            run_id, f"t{run_id}", "running", first + rows_per_report, rows)], []))
    return payloads


def absorb(runs: int = 20, rows_per_report: int = 100, reports: int = 400) -> dict[str, object]:
    from bfc.common import run_protocol as rp
    from bfc.coordinator.run_records import RunConfig
    from bfc.coordinator.service.run_lending import LendingSource, RunLending
    from bfc.coordinator.store.results_store import ResultsStore, open_database

    payloads = _report_payloads(runs, rows_per_report, reports)
    with tempfile.TemporaryDirectory(prefix="bfc-bench-absorb-") as folder:
        db = open_database(Path(folder) / "absorb.db")
        store = ResultsStore(db, "ebench")
        store.create_experiment("bench", "bench", "bench")
        config = RunConfig("no_critic", 0, 0, 1_000_000, 0)
        run_ids = store.create_runs(((config, "published") for _ in range(runs)), "bench")
        source = LendingSource(store, run_ids)
        lending = RunLending("ebench", source, store)
        member = lending.members.join("m1")
        tokens = {}
        for run_id, token in source.leases.lease(member.member_id, runs):
            config_text, blob = store.run_config_and_checkpoint(run_id)
            lending.runs.leased(member, run_id, token, config_text, blob)
            tokens[run_id] = token
        started = time.perf_counter()
        flushed_at = 0
        for count, payload in enumerate(payloads, start=1):
            reports_in = rp.decode_run_rows_query(payload, "ebench").runs
            for report in reports_in:  # checked (run_rows_checks.py), then written
                report.lease = tokens[report.run_id]
                lending.runs.accept(member, report)
            if (count - flushed_at) * rows_per_report >= 10_000:  # ~0.5 s of a big sweep
                store.flush()
                flushed_at = count
        store.flush()
        seconds = time.perf_counter() - started
        stored = next(db.query("select count(*) as n from generations"))["n"]
        db.close()
    if stored != reports * rows_per_report:
        raise AssertionError(f"stored {stored} rows of {reports * rows_per_report}")
    return {"rows": stored, "seconds": seconds, "rows_per_s": stored / seconds,
            "us_per_row": 1e6 * seconds / stored}


def wire_bytes() -> dict[str, object]:
    from bfc.common import run_protocol as rp
    from bfc.coordinator import run_checkpoints as checkpoint
    from bfc.coordinator.run import Run
    from bfc.coordinator.run_records import RunConfig

    report = _report_payloads(1, 100, 1)[0]
    state = checkpoint.dump(Run(1, RunConfig("bidi_ens_td_lambda", 0, 0, 6000)))
    lease = rp.encode_lease("ebench", [rp.LeasedRun(1, "t1", '{"variant": "x"}', state)], False)
    return {"report_bytes_per_row": len(report) / 100,
            "combined_ensemble_checkpoint_bytes": len(state), "lease_bytes": len(lease)}
