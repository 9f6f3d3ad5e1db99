"""The scale model checked with the real service: a first coordinator serving N joined
coordinator processes whose generations cost calibrated time without computing (issue 25;
docs/design.md §6 and §7).

    python -m bench.scale_simulation --members 1,4,16,64 --out bench/out/scale_simulation.json

For each N: a real first coordinator (``bfc-coordinator start`` through
bench/simulated_coordinator.py: real Zenoh on a free loopback port, a real SQLite file in a
temp folder, the real lease, report, row-check and span-verification code), and N real joined
processes (``join --connect``, the code path of ``start --procs``). Every process runs
bench/simulated_runs.py's stand-in steps: a generation sleeps the variant's calibrated CPU
time (``--calibration``: a JSON file of bench/simulated_runs.calibrate's figures, measured
first when absent), and its rows, checkpoints and final states are real-sized. To fit many
members on a small machine, the members' steps sleep ``slowdown`` times longer, chosen so that
every N sends about ``--rate`` rows/s in all: what changes with N is the number of members
(their reports, leases and liveliness), not the rows.

Measured over a window of ``--window`` seconds once every member holds runs: the first
coordinator's CPU (``/proc``, all threads, and by thread), its CPU per member generation, its
intake of rows and checkpoint bytes, the time of its SQLite writer, its span checks, and the
members' lease and report latencies (request to reply, at the member). Prints JSON and writes
it to ``--out``. The processes are ended by their pids when the window closes.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.messaging import free_port
from bench.processes import read_stat, threads_of

REPOSITORY = Path(__file__).resolve().parent.parent
#: generations timed per variant by the calibration (after 10 untimed)
CALIBRATION_GENERATIONS = 100


def _machine_busy() -> tuple[float, float]:
    """(busy, total) jiffies of the machine (/proc/stat's cpu line; steal counts as busy)."""
    fields = [int(value) for value in Path("/proc/stat").read_text().split("\n")[0].split()[1:]]
    idle = fields[3] + fields[4]
    return sum(fields) - idle, sum(fields)


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _percentile(values: list[float], share: float) -> float | None:
    if not values:
        return None
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, max(0, math.ceil(share * len(ordered)) - 1))]


def _latency_figures(samples: list[tuple[str, float, float]], kind: str) -> dict:
    values = [seconds * 1e3 for what, _, seconds in samples if what == kind]
    return {"count": len(values),
            "median_ms": round(statistics.median(values), 3) if values else None,
            "p95_ms": round(_percentile(values, 0.95), 3) if values else None,
            "max_ms": round(max(values), 3) if values else None}


def _command(role_arguments: list[str]) -> list[str]:
    return [sys.executable, "-m", "bench.simulated_coordinator", *role_arguments]


def plan(members: int, rate: float, mean_seconds: float) -> dict:
    """How N members send about ``rate`` rows/s: apply threads and runs per member, and the
    slowdown of their steps."""
    threads = max(1, round(rate * mean_seconds)) if members == 1 else 1
    per_member = rate / members
    slowdown = max(1.0, threads / (per_member * mean_seconds))
    return {"members": members, "threads_per_member": threads, "slowdown": round(slowdown, 3)}


def simulate(members: int, costs: dict[str, float], rate: float, window: float,
             generations: int, checkpoint_seconds: float, settle: float,
             join_timeout: float, keep: bool = False, workers: int | None = None) -> dict:
    mean_seconds = statistics.fmean(costs.values())
    shape = plan(members, rate, mean_seconds)
    threads, slowdown = shape["threads_per_member"], shape["slowdown"]
    seeds = max(2, math.ceil(2 * members * threads / len(costs)) + 1)
    folder = Path(tempfile.mkdtemp(prefix=f"bfc-scale-{members}-"))
    listen = f"tcp/127.0.0.1:{free_port()}"
    base = dict(os.environ, BFC_SIM_COSTS=json.dumps(costs), PYTHONPATH=str(REPOSITORY))
    processes: list[subprocess.Popen] = []
    log = open(folder / "processes.log", "w")  # noqa: SIM115 - closed in finally
    try:
        first = subprocess.Popen(
            _command(["start", "--variant", "all", "--runs", str(seeds), "--generations",
                      str(generations), "--listen", listen, "--db", str(folder / "results.db"),
                      "--quiet", "--workers", "1", "--apply-threads", "1",
                      "--max-active-runs", "1", "--checkpoint-seconds",
                      str(checkpoint_seconds)]),
            env=dict(base, BFC_SIM_STATS=str(folder / "first.json"),
                     BFC_SIM_OWNER_SECONDS="0.5"),
            cwd=REPOSITORY, stdout=log, stderr=log)
        processes.append(first)
        started = time.monotonic()
        for index in range(members):
            processes.append(subprocess.Popen(
                _command(["join", "--connect", listen, "--quiet", "--workers",
                          str(workers or threads),
                          "--apply-threads", str(threads), "--max-active-runs", str(threads),
                          "--checkpoint-seconds", str(checkpoint_seconds)]),
                env=dict(base, BFC_SIM_STATS=str(folder / f"member-{index}.json"),
                         BFC_SIM_SLOWDOWN=str(slowdown)),
                cwd=REPOSITORY, stdout=log, stderr=log))
        joined_after = _wait_for_members(folder / "first.json", members, first, join_timeout)
        time.sleep(settle)
        return _measure(folder, first, processes[1:], members, window) | {
            "plan": shape, "runs": seeds * len(costs), "generations_per_run": generations,
            "checkpoint_seconds": checkpoint_seconds,
            "seconds_until_every_member_joined": round(joined_after - started, 1),
            "folder": str(folder)}
    finally:
        for process in reversed(processes):
            if process.poll() is None:
                process.send_signal(signal.SIGKILL)
        for process in processes:
            process.wait()
        log.close()
        if not keep:
            shutil.rmtree(folder, ignore_errors=True)


def _wait_for_members(stats: Path, members: int, first: subprocess.Popen,
                      timeout: float) -> float:
    until = time.monotonic() + timeout
    while time.monotonic() < until:
        if first.poll() is not None:
            raise RuntimeError(f"the first coordinator exited ({first.returncode}); see "
                               f"{stats.parent / 'processes.log'}")
        body = _read_json(stats)
        if body is not None and body["counters"].get("members_alive", 0) >= members and \
                body["counters"].get("rows", 0) > 0:
            return time.monotonic()
        time.sleep(0.5)
    raise RuntimeError(f"not every member joined within {timeout:.0f} s")


def _measure(folder: Path, first: subprocess.Popen, member_processes: list[subprocess.Popen],
             members: int, window: float) -> dict:
    stats = folder / "first.json"
    before = _read_json(stats)
    first_before = read_stat(first.pid)
    threads_before = threads_of(first.pid)
    members_before = [read_stat(process.pid) for process in member_processes]
    busy_before = _machine_busy()
    t0 = time.monotonic()
    time.sleep(window)
    time.sleep(1.2)  # one more dump of every stats file
    after = _read_json(stats)
    t1 = after["monotonic"]
    first_after = read_stat(first.pid)
    threads_after = threads_of(first.pid)
    members_after = [read_stat(process.pid) for process in member_processes]
    busy_after = _machine_busy()
    span = t1 - before["monotonic"]
    counters = {key: after["counters"].get(key, 0) - before["counters"].get(key, 0)
                for key in after["counters"]}
    cpu = first_after[1] - first_before[1]
    rows = counters.get("rows", 0)
    by_thread: dict[str, float] = {}
    for tid, (name, seconds) in threads_after.items():
        earlier = threads_before.get(tid, (name, 0.0))[1]
        group = "main" if tid == first.pid else name.rstrip("0123456789-") or name
        by_thread[group] = by_thread.get(group, 0.0) + seconds - earlier
    samples, lifetime = [], []
    for index in range(members):
        body = _read_json(folder / f"member-{index}.json")
        if body is not None:
            lifetime += [tuple(sample) for sample in body["latencies"]]
            samples += [tuple(sample) for sample in body["latencies"] if t0 <= sample[1] <= t1]
    whole = after["counters"]
    member_cpu = sum(b[1] - a[1] for a, b in zip(members_before, members_after, strict=True)
                     if a is not None and b is not None)
    machine = (busy_after[0] - busy_before[0]) / max(1, busy_after[1] - busy_before[1])
    reports = counters.get("report_calls", 0)
    return {
        "window_s": round(span, 2),
        "first_cpu_s": round(cpu, 3),
        "first_cores_used": round(cpu / span, 4),
        "first_cpu_ms_per_member_generation": round(cpu / rows * 1e3, 4) if rows else None,
        "first_cpu_by_thread_s": {name: round(value, 3) for name, value in
                                  sorted(by_thread.items(), key=lambda item: -item[1])},
        "rows": rows,
        "rows_per_s": round(rows / span, 1),
        "reports": reports,
        "reports_per_s": round(reports / span, 2),
        "rows_per_report": round(rows / reports, 1) if reports else None,
        "report_handling_cpu_ms": round(counters.get("report_cpu_s", 0) / reports * 1e3, 4)
        if reports else None,
        "report_handling_cpu_s": round(counters.get("report_cpu_s", 0), 3),
        "report_bytes_per_s": round(counters.get("report_bytes", 0) / span),
        "leases_answered": counters.get("lease_calls", 0),
        "lease_handling_cpu_s": round(counters.get("lease_cpu_s", 0), 3),
        "checkpoints": counters.get("checkpoints", 0),
        "checkpoint_bytes_per_s": round(counters.get("checkpoint_bytes", 0) / span),
        "final_states": counters.get("final_states", 0),
        "sqlite_write_wall_share": round(sum(counters.get(f"sqlite_write_{kind}_wall_s", 0)
                                             for kind in ("rows_only", "with_state")) / span, 4),
        **{f"{name}_{kind}_{what}": round(counters.get(f"{name}_{kind}_{what}", 0), 4)
           for name in ("sqlite_write", "accept") for kind in ("rows_only", "with_state")
           for what in ("cpu_s", "wall_s", "calls")},
        "rows_without_state": counters.get("rows_without_state", 0),
        "sqlite_lease_read_wall_s": round(counters.get("sqlite_lease_read_wall_s", 0), 3),
        "spans_checked": counters.get("spans_checked", 0),
        "spans_waiting_at_end": after["counters"].get("spans_waiting", 0),
        "spans_skipped": counters.get("spans_skipped", 0),
        "verifier_cpu_s": round(counters.get("verifier_cpu_s", 0), 3),
        # span_checks.verify: its wall time includes the stand-in steps' sleeps (the kernels'
        # time), its CPU is the rest (restoring the start, batches, digests)
        "verify_wall_share": round(counters.get("verify_wall_s", 0) / span, 4),
        "verify_cpu_s": round(counters.get("verify_cpu_s", 0), 3),
        "verify_generations": counters.get("verify_generations", 0),
        "verify_cpu_ms_per_span": round(counters.get("verify_cpu_s", 0)
                                        / counters["verify_calls"] * 1e3, 2)
        if counters.get("verify_calls") else None,
        "lease_latency": _latency_figures(samples, "lease"),
        "report_latency": _latency_figures(samples, "report"),
        # from each member's start: its join and first leases all come at once
        "join_latency_from_start": _latency_figures(lifetime, "join"),
        "lease_latency_from_start": _latency_figures(lifetime, "lease"),
        "lease_handling_cpu_ms_from_start": round(
            whole.get("lease_cpu_s", 0) / whole["lease_calls"] * 1e3, 3)
        if whole.get("lease_calls") else None,
        "leases_answered_from_start": whole.get("lease_calls", 0),
        "members_quarantined": whole.get("members_quarantined", 0),
        "members_cpu_s": round(member_cpu, 2),
        "members_cpu_ms_per_generation": round(member_cpu / rows * 1e3, 4) if rows else None,
        "machine_busy_share": round(machine, 3),
    }


def sweep_figures(runs: int, generations: int) -> dict:
    """A short real sweep of Table 1's variants (``bfc-coordinator start --variant all``,
    bench/processes.py's run_coordinator): CPU per generation over the serving window and
    start to exit, and the cores used."""
    from bench.processes import run_coordinator

    with tempfile.TemporaryDirectory(prefix="bfc-scale-sweep-") as folder:
        measured = run_coordinator(["--variant", "all", "--runs", str(runs),
                                    "--generations", str(generations)], Path(folder))
    rows = int(measured["generation_rows"])
    wall = measured["wall_start_to_exit_s"]
    return {
        "command": " ".join(str(word) for word in measured["command"]),
        "generation_rows": rows,
        "serving_cpu_ms_per_generation": round(
            measured["serving_coordinator_cpu_ms_per_generation"], 3),
        "start_to_exit_cpu_ms_per_generation": round(
            1e3 * measured["cpu_total_wait4_s"] / rows, 3),
        "serving_cores_used": round(measured["serving_coordinator_cores_used"], 3),
        "cores_used_start_to_exit": round(measured["cpu_total_wait4_s"] / wall, 3),
        "wall_s": round(wall, 1),
        "time_to_first_generation_s": round(measured["time_to_first_generation_s"], 2),
    }


def absorb_split() -> dict:
    """bench/scale.py's ``absorb`` (run reports of 100 rows decoded, checked against their
    lease and written to SQLite on one thread, a flush per 10,000 rows), with the time of the
    flushes apart: the first coordinator's cost per row at high rates."""
    from bench.scale import absorb
    from bfc.coordinator.store import results_store

    real = results_store.ResultsStore.flush
    spent = [0.0, 0]

    def flush(self):
        started = time.perf_counter()
        try:
            return real(self)
        finally:
            spent[0] += time.perf_counter() - started
            spent[1] += 1

    results_store.ResultsStore.flush = flush
    try:
        figures = absorb()
    finally:
        results_store.ResultsStore.flush = real
    figures["sqlite_us_per_row"] = 1e6 * spent[0] / figures["rows"]
    figures["flushes"] = spent[1]
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.scale_simulation", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--members", default="1,4,16,64")
    parser.add_argument("--rate", type=float, default=800.0,
                        help="rows/s the members send in all (about)")
    parser.add_argument("--window", type=float, default=40.0)
    parser.add_argument("--settle", type=float, default=10.0)
    parser.add_argument("--generations", type=int, default=6000)
    parser.add_argument("--checkpoint-seconds", type=float, default=30.0)
    parser.add_argument("--join-timeout", type=float, default=600.0)
    parser.add_argument("--calibration", type=Path, default=None,
                        help="JSON of bench.simulated_runs.calibrate (default: measure it)")
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--keep", action="store_true", help="keep each N's temp folder")
    parser.add_argument("--member-workers", type=int, default=None,
                        help="each member's local rollout threads (--workers; default: one "
                             "per apply thread, as one per core by default)")
    parser.add_argument("--sweep-runs", type=int, default=2,
                        help="seeds per variant of the short real sweep measured first")
    parser.add_argument("--sweep-generations", type=int, default=300,
                        help="its generations per run (0: no sweep)")
    arguments = parser.parse_args()
    if arguments.calibration is not None:
        calibration = json.loads(arguments.calibration.read_text())
    else:
        from bench.simulated_runs import calibrate
        from bfc.coordinator.critics.registry import paper_variant_names
        calibration = calibrate(paper_variant_names(), CALIBRATION_GENERATIONS)
    costs = {name: figures["median_ms"] / 1e3 for name, figures in calibration.items()}
    from bench.machine import calibrate as machine_calibration

    results = {"calibration_ms_per_generation": calibration,
               "machine_calibration_at_start": machine_calibration(),
               "mean_calibrated_ms": round(statistics.fmean(costs.values()) * 1e3, 3),
               "machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                           "load_at_start": os.getloadavg()},
               "command": " ".join(sys.argv),
               "absorb": absorb_split(), "by_members": {}}
    if arguments.sweep_generations > 0:
        results["sweep"] = sweep_figures(arguments.sweep_runs, arguments.sweep_generations)
        print(json.dumps({"sweep": results["sweep"]}), file=sys.stderr, flush=True)
    for count in (int(text) for text in arguments.members.split(",")):
        figures = simulate(count, costs, arguments.rate, arguments.window,
                           arguments.generations, arguments.checkpoint_seconds,
                           arguments.settle, arguments.join_timeout, arguments.keep,
                           arguments.member_workers)
        figures["load_at_end"] = os.getloadavg()
        results["by_members"][str(count)] = figures
        print(json.dumps({str(count): figures}), file=sys.stderr, flush=True)
        if arguments.out is not None:
            arguments.out.parent.mkdir(parents=True, exist_ok=True)
            arguments.out.write_text(json.dumps(results, indent=2))
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
