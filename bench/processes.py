"""End-to-end figures: ``bfc-coordinator start`` as a subprocess, watched from outside.

Each measured run is ``[sys.executable, "-m", "bfc.coordinator.app", "start", ...]`` with
``--quiet``, a free loopback port and a database in a temp folder. While it runs the bench
polls, every 0.1 s:

- the database (read-only SQLite connection, WAL) until the first ``generations`` row is
  visible: *time to first generation* (it includes up to one flush interval, 0.5 s, of the
  coordinator buffering rows: what a user querying the database sees);
- ``/proc/<pid>/stat`` of the coordinator (utime + stime: its own CPU, all threads) and of its
  children (the local workers, ``python -m bfc.workers.cli`` processes it starts and waits for),
  listed by ``/proc/<pid>/task/*/children`` (or, without it, by the ppid field of every
  ``/proc/*/stat``). The last sample of each process before it exits is its CPU time (at most
  one 0.1 s poll early); the sample taken at the first generation row splits off the start-up
  (imports, kernel loading, spawning). The same is sampled per thread
  (``/proc/<pid>/task/<tid>/stat``) and grouped into the main thread, other Python threads (the
  apply pool) and Zenoh's named Rust threads. The bench's own CPU while watching is reported
  (``bench_monitor_cpu_s``): it competes for the same cores.

When the coordinator exits, ``os.wait4`` returns its rusage, which is exact and covers the
coordinator plus every child it waited for (the workers): a cross-check of the sampled sum.
CPU share = CPU seconds / wall seconds (1.0 = one core busy), and / (wall x cores) of the
machine.
"""

from __future__ import annotations

import os
import resource
import sqlite3
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.machine import REPO, source_digest
from bench.messaging import free_port

_POLL = 0.1
_TICKS = os.sysconf("SC_CLK_TCK")


def read_stat(pid: int) -> tuple[int, float] | None:
    """(ppid, utime + stime in seconds) of a live process, None if it is gone."""
    try:
        data = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = data[data.rindex(")") + 2 :].split()  # fields 3.. (comm may hold spaces)
    return int(fields[1]), (int(fields[11]) + int(fields[12])) / _TICKS


def children_of(pid: int) -> dict[int, float]:
    """CPU seconds of every live child of ``pid``: the kernel's list of each of its threads'
    children (``/proc/PID/task/TID/children``), else a scan of every ``/proc/*/stat``."""
    pids: set[int] = set()
    try:
        for task in os.scandir(f"/proc/{pid}/task"):
            try:
                pids.update(int(c) for c in Path(task.path, "children").read_text().split())
            except OSError:  # the thread ended meanwhile
                continue
        listed = True
    except OSError:
        listed = False
    if not listed or not Path(f"/proc/{pid}/task/{pid}/children").exists():
        pids = {int(e.name) for e in os.scandir("/proc") if e.name.isdigit()}
    found = {}
    for child in pids:
        stat = read_stat(child)
        if stat is not None and stat[0] == pid:
            found[child] = stat[1]
    return found


def threads_of(pid: int) -> dict[int, tuple[str, float]]:
    """(thread name, utime + stime) of every live thread of ``pid``: Python threads keep the
    process name (3.11 does not name OS threads), Zenoh's Rust runtime names its own."""
    found = {}
    try:
        tasks = list(os.scandir(f"/proc/{pid}/task"))
    except OSError:
        return found
    for task in tasks:
        try:
            data = Path(task.path, "stat").read_text()
        except OSError:
            continue
        name = data[data.index("(") + 1 : data.rindex(")")]
        fields = data[data.rindex(")") + 2 :].split()
        found[int(task.name)] = (name, (int(fields[11]) + int(fields[12])) / _TICKS)
    return found


def _by_thread(pid: int, samples: dict[int, tuple[str, float]]) -> dict[str, float]:
    """CPU seconds per group: the main thread, other Python threads, each Rust thread name
    (numbered pools such as ``rx-1`` merged as ``rx-*``)."""
    groups: dict[str, float] = {}
    for tid, (name, seconds) in samples.items():
        if tid == pid:
            group = "main thread"
        elif name.startswith("python"):
            group = "other Python threads"
        else:
            group = name.rstrip("0123456789").rstrip("-_") + "-*" if name[-1:].isdigit() else name
        groups[group] = groups.get(group, 0.0) + seconds
    return dict(sorted(groups.items(), key=lambda item: -item[1]))


def _generation_rows(db_path: Path) -> int:
    """Generation rows visible in the database now (0 if it or its schema is not there yet)."""
    if not db_path.exists():
        return 0
    try:
        connection = sqlite3.connect(f"file:{db_path}?mode=ro", uri=True, timeout=0.2)
        try:
            return int(connection.execute("SELECT count(*) FROM generations").fetchone()[0])
        finally:
            connection.close()
    except sqlite3.Error:
        return 0


def _run_summary(db_path: Path) -> dict[str, object]:
    connection = sqlite3.connect(f"file:{db_path}?mode=ro", uri=True, timeout=5.0)
    try:
        generations = connection.execute("SELECT count(*) FROM generations").fetchone()[0]
        statuses = dict(connection.execute("SELECT status, count(*) FROM runs GROUP BY status"))
        train = connection.execute(
            "SELECT avg(train_seconds) * 1000, max(train_seconds) * 1000 FROM generations"
        ).fetchone()
    finally:
        connection.close()
    return {
        "generation_rows": int(generations),
        "run_statuses": statuses,
        "train_ms_mean": train[0],
        "train_ms_max": train[1],
    }


def run_coordinator(
    arguments: list[str],
    workdir: Path,
    env: dict[str, str] | None = None,
    timeout: float = 900.0,
    launcher: list[str] | None = None,
) -> dict[str, object]:
    """Run ``bfc-coordinator start ARGUMENTS --quiet --listen ... --db ...`` and measure it
    (``launcher`` replaces ``-m bfc.coordinator.app``, e.g. to run it under a profiler)."""
    db_path = workdir / "results.db"
    listen = f"tcp/127.0.0.1:{free_port()}"
    command = [sys.executable, *(launcher or ["-m", "bfc.coordinator.app"]), "start", *arguments,
               "--quiet", "--listen", listen, "--db", str(db_path)]
    log_path = workdir / "coordinator.log"
    monitor = resource.getrusage(resource.RUSAGE_SELF)
    with open(log_path, "wb") as log:
        started = time.perf_counter()
        process = subprocess.Popen(command, cwd=REPO, env=env, stdin=subprocess.DEVNULL,
                                   stdout=log, stderr=subprocess.STDOUT)
        first_row = None
        own = 0.0
        workers: dict[int, float] = {}
        threads: dict[int, tuple[str, float]] = {}  # coordinator threads, last sample
        threads_at_first_row: dict[int, tuple[str, float]] = {}
        worker_threads: dict[int, dict[int, tuple[str, float]]] = {}
        at_first_row: tuple[float, float] | None = None
        try:
            while True:
                pid, status, usage = os.wait4(process.pid, os.WNOHANG)
                now = time.perf_counter()
                if pid:
                    break
                if now - started > timeout:
                    raise TimeoutError(f"{' '.join(command)} took longer than {timeout} s")
                stat = read_stat(process.pid)
                if stat is not None:
                    own = stat[1]
                workers.update(children_of(process.pid))
                threads.update(threads_of(process.pid))
                for worker in workers:
                    worker_threads.setdefault(worker, {}).update(threads_of(worker))
                if first_row is None and _generation_rows(db_path) > 0:
                    first_row = now
                    at_first_row = (own, sum(workers.values()))
                    threads_at_first_row = dict(threads)
                time.sleep(_POLL)
        except BaseException:  # timeout, Ctrl-C, SIGTERM: stop the coordinator we started
            process.terminate()  # it stops its workers and exits cleanly
            try:
                process.wait(15)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
            raise
        ended = time.perf_counter()
    after = resource.getrusage(resource.RUSAGE_SELF)
    process.returncode = os.waitstatus_to_exitcode(status)
    if process.returncode != 0:
        tail = log_path.read_text(errors="replace")[-3000:]
        raise RuntimeError(f"coordinator exited with {process.returncode}:\n{tail}")
    exact = usage.ru_utime + usage.ru_stime
    worker_cpu = sum(workers.values())
    result: dict[str, object] = {
        "command": command,
        "wall_start_to_exit_s": ended - started,
        "time_to_first_generation_s": None if first_row is None else first_row - started,
        "cpu_coordinator_s": own,
        "cpu_workers_s": worker_cpu,
        "worker_processes": len(workers),
        "cpu_total_wait4_s": exact,
        "cpu_unaccounted_s": exact - own - worker_cpu,
        "bench_monitor_cpu_s": (after.ru_utime + after.ru_stime)
        - (monitor.ru_utime + monitor.ru_stime),
        "cores": os.cpu_count(),
        "coordinator_cpu_by_thread_s": _by_thread(process.pid, threads),
        "workers_cpu_by_thread_s": _merge(
            [_by_thread(worker, samples) for worker, samples in worker_threads.items()]
        ),
        **_run_summary(db_path),
    }
    wall = ended - started
    result["coordinator_cores_used"] = own / wall
    result["workers_cores_used"] = worker_cpu / wall
    if first_row is not None and at_first_row is not None:
        window = ended - first_row
        result["serving_window_s"] = window
        result["serving_coordinator_cores_used"] = (own - at_first_row[0]) / window
        result["serving_workers_cores_used"] = (worker_cpu - at_first_row[1]) / window
        result["serving_coordinator_cpu_ms_per_generation"] = (
            1e3 * (own - at_first_row[0]) / max(1, int(result["generation_rows"]))
        )
        serving = {
            tid: (name, seconds - threads_at_first_row.get(tid, (name, 0.0))[1])
            for tid, (name, seconds) in threads.items()
        }
        result["serving_coordinator_cpu_by_thread_ms_per_generation"] = {
            group: 1e3 * seconds / max(1, int(result["generation_rows"]))
            for group, seconds in _by_thread(process.pid, serving).items()
        }
    return result


def _merge(tables: list[dict[str, float]]) -> dict[str, float]:
    merged: dict[str, float] = {}
    for table in tables:
        for key, value in table.items():
            merged[key] = merged.get(key, 0.0) + value
    return dict(sorted(merged.items(), key=lambda item: -item[1]))


def ensure_warm(variants: list[str], initial_digest: str) -> dict[str, object]:
    """Load these variants' kernels into the inherited numba cache in an untimed child, so the
    timed run finds a warm cache: compiling them there if no earlier section did (``--sections``
    without ``inprocess``) or if someone edited bfc's sources since the bench started."""
    started = time.perf_counter()
    code = "import sys; from bfc.coordinator.warm_up import warm_up; warm_up(sys.argv[1:])"
    subprocess.run([sys.executable, "-c", code, *variants], cwd=REPO, check=True,
                   stdin=subprocess.DEVNULL, capture_output=True)
    digest = source_digest()
    return {"digest": digest, "source_changed_since_start": digest != initial_digest,
            "prewarm_s": time.perf_counter() - started}


def sweep(variants: list[str], runs: int, generations: int, workers: int,
          initial_digest: str) -> dict[str, object]:
    """An R-runs-per-variant sweep: aggregate generations per second."""
    cache = ensure_warm(variants, initial_digest)
    with tempfile.TemporaryDirectory(prefix="bfc-bench-sweep-") as folder:
        result = run_coordinator(
            ["--variant", ",".join(variants), "--runs", str(runs),
             "--generations", str(generations), "--workers", str(workers)],
            Path(folder),
        )
    total = int(result["generation_rows"])
    result.update(
        variants=variants, runs=len(variants) * runs, generations_per_run=generations,
        workers=workers, cache=cache,
        generations_per_s=total / result["serving_window_s"],
        generations_per_s_start_to_exit=total / result["wall_start_to_exit_s"],
    )
    return result


def start_times(warm_repeats: int, empty_cache: Path | None = None) -> dict[str, object]:
    """Time to first generation with an empty numba cache (``empty_cache``, else a fresh temp
    folder), then ``warm_repeats`` times with that cache warm."""
    arguments = ["--variant", "bidi_ens_td_lambda", "--generations", "5"]
    with tempfile.TemporaryDirectory(prefix="bfc-bench-numba-") as temporary:
        cache = str(empty_cache or temporary)
        if any(path.is_file() for path in Path(cache).rglob("*")):
            raise RuntimeError(f"{cache} is not empty: no cold start possible")
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        attempts = []
        for index in range(1 + warm_repeats):
            with tempfile.TemporaryDirectory(prefix="bfc-bench-start-") as folder:
                attempts.append(run_coordinator(arguments, Path(folder), env=env))
            attempts[-1]["cache"] = "cold" if index == 0 else "warm"
            attempts[-1]["numba_cache_dir"] = cache
    warm = [a["time_to_first_generation_s"] for a in attempts[1:]]
    return {
        "command": attempts[0]["command"],
        "cold_first_generation_s": attempts[0]["time_to_first_generation_s"],
        "cold_start_to_exit_s": attempts[0]["wall_start_to_exit_s"],
        "warm_first_generation_s": min(warm),
        "warm_first_generation_all_s": warm,
        "warm_start_to_exit_s": min(a["wall_start_to_exit_s"] for a in attempts[1:]),
        "attempts": attempts,
    }


def single_run(initial_digest: str, generations: int | None = None) -> dict[str, object]:
    """The README's main job: one bidi_ens_td_lambda run with defaults (6000 generations,
    one local worker per core), warm cache, wall time from start to exit."""
    cache = ensure_warm(["bidi_ens_td_lambda"], initial_digest)
    arguments = ["--variant", "bidi_ens_td_lambda"]
    if generations is not None:
        arguments += ["--generations", str(generations)]
    with tempfile.TemporaryDirectory(prefix="bfc-bench-single-") as folder:
        result = run_coordinator(arguments, Path(folder), timeout=1800.0)
    result["cache"] = cache
    result["generations_per_s"] = result["generation_rows"] / result["serving_window_s"]
    return result
