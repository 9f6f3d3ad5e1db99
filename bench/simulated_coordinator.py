"""``python -m bench.simulated_coordinator start|join ...``: the real ``bfc-coordinator``, with
stand-in runs (bench/simulated_runs.py) and counters, for the scale simulation
(bench/scale_simulation.py).

The command line is ``bfc-coordinator``'s own. The environment says what to install:

- ``BFC_SIM_COSTS``: JSON {variant: seconds per generation}, what a stand-in step sleeps;
  ``BFC_SIM_SLOWDOWN`` multiplies it for the runs this process computes (members: fewer
  generations per process, so that many fit on a small machine);
- ``BFC_SIM_OWNER_SECONDS``: on a first coordinator, what a step of its own runs sleeps
  (long: the simulation measures what serving members costs it, not its own runs); a span it
  verifies sleeps the unslowed cost;
- ``BFC_SIM_STATS``: a JSON file this process rewrites every second with its counters.

Counters of a first coordinator: CPU and wall time in ``RunLending.answer_lease`` and
``receive_run_rows`` (the loop's thread), the rows, checkpoint and final-state bytes accepted
(``LeasedRuns.accept``), the SQLite writer's time (``ResultsStore._flush_now``) and its reads
for leases (``run_config_and_checkpoint``), and the span verifier's checks and CPU. Of a member:
each query to the first coordinator (join, lease, report), its send time and its latency from
request to reply. Nothing else changes: the patched functions call the real ones.
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time
from collections import defaultdict

from bench import simulated_runs

_lock = threading.Lock()
_counters: dict[str, float] = defaultdict(float)
_latencies: list[tuple[str, float, float]] = []  #: (query kind, sent at, seconds to reply)
_objects: dict[str, object] = {}


def _timed(owner, name: str, counter, extra=None) -> None:
    """Wrap ``owner.name`` so that its thread CPU and wall seconds and calls add up under
    ``counter`` (a name, or a function of the call's arguments giving one, read before the
    call); ``extra(arguments)`` counts more after it."""
    real = getattr(owner, name)

    def wrapper(*arguments, **keywords):
        named = counter if isinstance(counter, str) else counter(arguments)
        cpu, wall = time.thread_time(), time.perf_counter()
        try:
            return real(*arguments, **keywords)
        finally:
            with _lock:
                _counters[named + "_cpu_s"] += time.thread_time() - cpu
                _counters[named + "_wall_s"] += time.perf_counter() - wall
                _counters[named + "_calls"] += 1
                if extra is not None:
                    extra(arguments)

    setattr(owner, name, wrapper)


def _accept_kind(arguments) -> str:
    report = arguments[2]
    if report.checkpoint is not None or report.final_state is not None:
        return "accept_with_state"
    return "accept_rows_only"


def _flush_kind(arguments) -> str:
    buffer = arguments[0].buffer
    if buffer.checkpoints or buffer.final_states:
        return "sqlite_write_with_state"
    return "sqlite_write_rows_only"


def _count_report(arguments) -> None:
    asked = arguments[1]
    _counters["report_bytes"] += asked.nbytes


def _count_accept(arguments) -> None:
    report = arguments[2]
    _counters["rows"] += len(report.rows)
    if report.checkpoint is None and report.final_state is None:
        _counters["rows_without_state"] += len(report.rows)
    if report.checkpoint is not None:
        _counters["checkpoints"] += 1
        _counters["checkpoint_bytes"] += len(report.checkpoint[1])
    if report.final_state is not None:
        _counters["final_states"] += 1
        _counters["final_state_bytes"] += len(report.final_state[1])


def _count_span(arguments) -> None:
    span = arguments[0]
    _counters["verify_generations"] += span.end_step - span.start_step


def _instrument_first() -> None:
    from bfc.coordinator.service import leased_run_rows, run_lending, span_checks
    from bfc.coordinator.store import results_store

    _timed(run_lending.RunLending, "answer_lease", "lease")
    _timed(run_lending.RunLending, "receive_run_rows", "report", _count_report)
    _timed(leased_run_rows.LeasedRuns, "accept", _accept_kind, _count_accept)
    _timed(results_store.ResultsStore, "_flush_now", _flush_kind)
    _timed(results_store.ResultsStore, "run_config_and_checkpoint", "sqlite_lease_read")
    _timed(span_checks, "verify", "verify", _count_span)
    real_init = run_lending.RunLending.__init__

    def init(self, *arguments, **keywords):
        real_init(self, *arguments, **keywords)
        _objects["lending"] = self

    run_lending.RunLending.__init__ = init


def _instrument_member() -> None:
    from bfc.coordinator.service import member_zenoh_edge

    real_asker = member_zenoh_edge.FirstCoordinatorLink.asker

    def asker(self, key):
        ask = real_asker(self, key)
        kind = str(key).rsplit("/", 1)[-1]

        def timed_ask(payload):
            sent = time.monotonic()
            try:
                return ask(payload)
            finally:
                with _lock:
                    _latencies.append((kind, sent, time.monotonic() - sent))

        return timed_ask

    member_zenoh_edge.FirstCoordinatorLink.asker = asker


def _dump_loop(path: str, role: str) -> None:
    while True:
        time.sleep(1.0)
        _dump(path, role)


def _dump(path: str, role: str) -> None:
    with _lock:
        figures = dict(_counters)
        latencies = list(_latencies)
    lending = _objects.get("lending")
    if lending is not None:
        verifier = lending.verifier
        figures["spans_checked"] = verifier.checked
        figures["spans_waiting"] = verifier.pending()
        figures["spans_skipped"] = verifier.skipped
        figures["verifier_cpu_s"] = verifier.cpu_seconds
        figures["members_alive"] = len(list(lending.members.alive()))
        figures["members_quarantined"] = len(list(lending.members.quarantined()))
    body = {"role": role, "pid": os.getpid(), "monotonic": time.monotonic(),
            "process_cpu_s": time.process_time(), "counters": figures,
            "latencies": latencies}
    temporary = f"{path}.tmp"
    with open(temporary, "w") as file:
        json.dump(body, file)
    os.replace(temporary, path)


def main() -> None:
    costs = json.loads(os.environ.get("BFC_SIM_COSTS", "{}"))
    slowdown = float(os.environ.get("BFC_SIM_SLOWDOWN", "1"))
    role = "first" if sys.argv[1:2] in (["start"], ["resume"]) else "member"
    slowed = {name: seconds * slowdown for name, seconds in costs.items()}
    if role == "first":
        simulated_runs.install(slowed, verify_seconds=costs, owner_seconds=float(
            os.environ.get("BFC_SIM_OWNER_SECONDS", "0.5")))
    else:
        simulated_runs.install(slowed)
    # No kernel is needed by a stand-in step: skip the warm-up (a cold one compiles for
    # seconds; an initial state's few numba calls load their kernels when first made).
    from bfc.coordinator.app import launch
    launch.warm_up = lambda variants: None
    launch.warm_up_with_status = lambda *arguments, **keywords: None
    if role == "first":
        _instrument_first()
    else:
        _instrument_member()
    stats = os.environ.get("BFC_SIM_STATS")
    if stats:
        threading.Thread(target=_dump_loop, args=(stats, role), daemon=True,
                         name="bench-stats").start()
    from bfc.coordinator.app.commands import main as commands_main

    try:
        commands_main()
    finally:
        if stats:
            _dump(stats, role)


if __name__ == "__main__":
    main()
