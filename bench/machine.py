"""Where and when the benchmark ran, and a calibration workload to normalise timings by.

The machine is shared and noisy (other processes, other engineers' test suites), so every
timing is also reported as a ratio to two fixed workloads timed in the same process:

- ``numpy``: 3 rounds of sort, exp and cumsum of a fixed float64[100,000] (single-threaded
  numpy, like the project's own numpy code; not a matmul: bfc uses no BLAS, and OpenBLAS's
  worker threads on this loaded 2-core machine made 20 192x192 matmuls take 15 ms to 565 ms);
- ``numba``: 10,000,000 iterations of a SplitMix64-style integer hash loop in one
  ``@numba.njit`` kernel (scalar, branch-free, like the rollout and critic kernels).

Each is timed 15 times (after one untimed call) and the median is kept. Calibration is taken
at the start and at the end of the benchmark; ratios use the median of all samples.
"""

from __future__ import annotations

import os
import platform
import statistics
import subprocess
import sys
import time
from datetime import UTC, datetime
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numba
import numpy as np

import bfc.common  # noqa: F401  (configures numba's cache folder before the kernel below)

REPO = Path(__file__).resolve().parent.parent

_ARRAY_SIZE = 100_000
_NUMPY_ROUNDS = 3
_HASH_ITERATIONS = 10_000_000
_REPEATS = 15


@numba.njit(cache=True)
def _hash_loop(iterations: int) -> int:
    """A fixed scalar integer workload: SplitMix64 finaliser over a counter, summed."""
    total = np.uint64(0)
    state = np.uint64(0x9E3779B97F4A7C15)
    for i in range(iterations):
        z = state + np.uint64(i) * np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        total += z ^ (z >> np.uint64(31))
    return int(total & np.uint64(0xFFFFFFFF))


def _numpy_loop(x: np.ndarray) -> float:
    total = 0.0
    for _ in range(_NUMPY_ROUNDS):
        total += float(np.cumsum(np.exp(np.sort(x)))[-1])
    return total


def _median_ms(function, *args) -> float:
    function(*args)  # untimed: compile / load, caches
    samples = []
    for _ in range(_REPEATS):
        started = time.perf_counter()
        function(*args)
        samples.append((time.perf_counter() - started) * 1e3)
    return statistics.median(samples)


_CPU_STATES = ("user", "nice", "system", "idle", "iowait", "irq", "softirq", "steal")


def cpu_times() -> list[int] | None:
    """The machine's CPU time per state (jiffies, all CPUs) from /proc/stat; None elsewhere."""
    try:
        fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()
    except OSError:
        return None
    return [int(value) for value in fields[1 : 1 + len(_CPU_STATES)]]


def cpu_shares(before: list[int] | None, after: list[int] | None) -> dict[str, float] | None:
    """Percent of the machine's CPU time in each state between two :func:`cpu_times`.

    ``steal`` is time the hypervisor gave our vCPUs to other guests: on this shared VM it
    comes and goes, and a section measured under steal runs slower by about that share."""
    if before is None or after is None:
        return None
    deltas = [b - a for a, b in zip(before, after, strict=True)]
    total = sum(deltas)
    if total <= 0:
        return None
    pairs = zip(_CPU_STATES, deltas, strict=True)
    return {name: round(100.0 * delta / total, 1) for name, delta in pairs}


def calibrate() -> dict[str, float]:
    """Median ms of each calibration workload, now, in this process."""
    rng = np.random.default_rng(12345)
    x = rng.random(_ARRAY_SIZE)
    return {
        "numpy_ms": _median_ms(_numpy_loop, x),
        "numba_ms": _median_ms(_hash_loop, _HASH_ITERATIONS),
        "loadavg_1m": os.getloadavg()[0],
    }


def calibration_summary(samples: list[dict[str, float]]) -> dict[str, object]:
    return {
        "description": (
            f"numpy: {_NUMPY_ROUNDS} x sort+exp+cumsum of float64[{_ARRAY_SIZE:,}]; "
            f"numba: {_HASH_ITERATIONS:,} SplitMix64 hash iterations; median of {_REPEATS}"
        ),
        "samples": samples,
        "numpy_ms": statistics.median(s["numpy_ms"] for s in samples),
        "numba_ms": statistics.median(s["numba_ms"] for s in samples),
    }


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _package(name: str) -> str:
    try:
        return version(name)
    except PackageNotFoundError:
        return "not installed"


def _git(*args: str) -> str | None:
    """A read-only git query in the repository (None if git is unavailable)."""
    try:
        done = subprocess.run(
            ["git", *args], cwd=REPO, capture_output=True, text=True, timeout=20, check=True
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip()


def machine_info() -> dict[str, object]:
    meminfo = {}
    try:
        for line in Path("/proc/meminfo").read_text().splitlines()[:3]:
            key, value = line.split(":", 1)
            meminfo[key] = value.strip()
    except OSError:
        pass
    status = _git("status", "--porcelain")
    return {
        "platform": platform.platform(),
        "cpu_model": _cpu_model(),
        "nproc": os.cpu_count(),
        "memory": meminfo,
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "numba": numba.__version__,
        "zenoh": _package("eclipse-zenoh"),
        "msgpack": _package("msgpack"),
        "git_commit": _git("rev-parse", "HEAD"),
        "git_dirty": None if status is None else bool(status),
        "git_dirty_files": None if status is None else len(status.splitlines()),
        "source_digest": source_digest(),
        "numba_cache_dir": os.environ.get("NUMBA_CACHE_DIR"),
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "loadavg_start": list(os.getloadavg()),
    }


def source_digest() -> str:
    """The digest that keys bfc's numba cache folder (common/numba_cache.py): if it changes
    during the benchmark, someone edited the tree and subprocesses compiled afresh."""
    from bfc.common.numba_cache import source_digest as digest

    return digest(REPO)
