"""Where a generation's time goes: compiled kernels versus the Python around them.

Kernel accounting: every numba dispatcher that a ``common``/``coordinator``/``workers``
module holds as a global is replaced, in that module's namespace and only in this process,
by a timing wrapper (after warm-up, so nothing needs compiling any more; the originals are
restored afterwards). Kernels calling kernels inside compiled code are not affected, so each
Python-to-kernel call is timed once. Each kernel call is attributed to the phase of
:func:`bench.inprocess.timed_step` whose interval contains it; a phase's *Python overhead* is
its wall time minus its kernels' time (argument checks, numpy glue, dataclasses, seeds).

cProfile: the same loop under ``cProfile``. numba dispatchers report their calls to an active
profiler under the Python function's name, so each kernel is one entry whose own time is the
kernel's, and everything else is Python (or numpy's C functions called from Python). cProfile
slows Python down, so the split above is the honest figure and this list says which functions.

Service profile (``python -m bench.breakdown serve OUT -- start ARGS``): a child that runs
``bfc-coordinator`` under cProfile, in the main thread (the service loop) and in every thread
started after its kernel warm-up (``threading.setprofile`` gives each new thread, e.g. the
pool that applies results, its own profiler; their stats are merged). Zenoh's own threads
only run the callbacks that enqueue and are not profiled. The parent reads the stats back;
"ms per generation" adds up all threads, and time blocked on locks and queues is "waiting".

Compile times (``python -m bench.breakdown compile VARIANT``): a child on an empty numba cache
folder runs ``bfc.coordinator.warm_up.warm_up([VARIANT])`` with numba's ``numba:compile`` event
recorder on, and reports each function's compile seconds, inclusive (with the functions it
compiles on the way) and exclusive: what a cold start spends where.
"""

from __future__ import annotations

import cProfile
import pstats
import sys
import tempfile
import threading
import time
import types
from contextlib import contextmanager
from pathlib import Path

from numba.core.dispatcher import Dispatcher

from bench.inprocess import PHASES, plain_step, timed_step
from bfc.coordinator.run import Run
from bfc.coordinator.run_records import RunConfig
from bfc.coordinator.warm_up import warm_up

_PACKAGES = ("common", "coordinator", "workers")


def _make_timer(kernel, label: str, events: list):
    clock = time.perf_counter

    def timed(*args, **kwargs):
        started = clock()
        try:
            return kernel(*args, **kwargs)
        finally:
            events.append((label, started, clock()))

    name = f"kernel:{label}"
    code = timed.__code__.replace(co_name=name, co_qualname=name)
    return types.FunctionType(code, timed.__globals__, name, None, timed.__closure__)


@contextmanager
def kernel_timers():
    """Yield a list that collects (kernel, start, end) for every Python-level kernel call."""
    events: list[tuple[str, float, float]] = []
    replaced = []
    timers: dict[int, object] = {}
    for module_name, module in list(sys.modules.items()):
        if module is None or module_name.split(".")[0] not in _PACKAGES:
            continue
        for attr, value in list(vars(module).items()):
            if isinstance(value, Dispatcher):
                label = f"{value.py_func.__module__.rsplit('.', 1)[-1]}.{value.__name__}"
                timer = timers.setdefault(id(value), _make_timer(value, label, events))
                replaced.append((module, attr, value))
                setattr(module, attr, timer)
    try:
        yield events
    finally:
        for module, attr, value in replaced:
            setattr(module, attr, value)


def phase_breakdown(variant: str, burn_in: int, generations: int) -> dict[str, object]:
    """Mean ms per generation of each phase, its kernels and its Python overhead."""
    warm_up([variant])
    run = Run(1, RunConfig(variant, seed=2000, sensing=0, generations=burn_in + generations + 2))
    for _ in range(burn_in):
        plain_step(run)
    config, state = run.config, run.state()
    wall = dict.fromkeys(PHASES, 0.0)
    kernels: dict[str, dict[str, float]] = {phase: {} for phase in PHASES}
    with kernel_timers() as events:
        for _ in range(generations):
            marks: dict[str, tuple[float, float]] = {}
            events.clear()
            state, _, seconds, _ = timed_step(config, state, marks)
            for phase in PHASES:
                wall[phase] += seconds[phase]
            for label, start, end in events:
                phase = next(
                    (p for p in PHASES[:5] if marks[p][0] <= start and end <= marks[p][1]),
                    "other",
                )
                kernels[phase][label] = kernels[phase].get(label, 0.0) + end - start
    result = {}
    for phase in PHASES[:-1]:
        kernel_ms = 1e3 * sum(kernels[phase].values()) / generations
        wall_ms = 1e3 * wall[phase] / generations
        result[phase] = {
            "wall_ms": wall_ms,
            "kernel_ms": kernel_ms,
            "python_ms": wall_ms - kernel_ms,
            "kernels": {k: 1e3 * v / generations for k, v in sorted(kernels[phase].items())},
        }
    total_kernel = sum(p["kernel_ms"] for p in result.values())
    total = 1e3 * wall["total"] / generations
    return {
        "variant": variant,
        "generations": generations,
        "phases": result,
        "total_ms": total,
        "kernel_ms": total_kernel,
        "python_ms": total - total_kernel,
        "python_share": (total - total_kernel) / total,
    }


def kernel_names() -> set[tuple[str, str]]:
    """(source file, function name) of every numba kernel of bfc's modules."""
    import bfc.common.domain  # noqa: F401  (the modules whose kernels a generation calls)
    import bfc.coordinator.critics  # noqa: F401
    import bfc.coordinator.run  # noqa: F401

    names = set()
    for module_name, module in list(sys.modules.items()):
        if module is None or module_name.split(".")[0] not in _PACKAGES:
            continue
        for value in list(vars(module).values()):
            if isinstance(value, Dispatcher):
                code = value.py_func.__code__
                names.add((code.co_filename, code.co_name))
    return names


def top_functions(stats: pstats.Stats, per: int, limit: int = 20) -> list[dict[str, object]]:
    """The ``limit`` functions with the most own time, per generation (``per`` of them)."""
    kernels = kernel_names()
    rows = []
    for (filename, line, function), (_, calls, own, cumulative, _) in stats.stats.items():
        short = filename
        for marker in ("/site-packages/", "/work/main/", "/lib/python3"):
            if marker in filename:
                short = filename.split(marker, 1)[1]
                break
        rows.append({
            "function": f"{short}:{line}({function})" if line else function,
            "calls_per_generation": calls / per,
            "own_ms_per_generation": 1e3 * own / per,
            "cumulative_ms_per_generation": 1e3 * cumulative / per,
            "kernel": (filename, function) in kernels,
        })
    rows.sort(key=lambda row: -row["own_ms_per_generation"])
    return rows[:limit]


#: own time of these is the service loop waiting (for events, a lock), not working
_WAITS = (
    "<method 'acquire' of '_thread.lock' objects>",
    "<built-in method time.sleep>",
    "<method 'get' of '_queue.SimpleQueue' objects>",
    # zenoh's Python callback threads live inside one Rust closure, blocked on its channel
    "<built-in method pyo3-closure>",
)


def _summary(stats: pstats.Stats, per: int) -> dict[str, float]:
    kernels = kernel_names()
    own = [((f[0], f[2]), v[2]) for f, v in stats.stats.items()]
    kernel = sum(t for name, t in own if name in kernels)
    waiting = sum(t for name, t in own if name[1] in _WAITS)
    total = sum(t for _, t in own)
    return {"profiled_ms_per_generation": 1e3 * total / per,
            "waiting_ms_per_generation": 1e3 * waiting / per,
            "kernel_ms_per_generation": 1e3 * kernel / per,
            "python_ms_per_generation": 1e3 * (total - kernel - waiting) / per}


def cprofile_run(variant: str, burn_in: int, generations: int) -> dict[str, object]:
    warm_up([variant])
    run = Run(1, RunConfig(variant, seed=3000, sensing=0, generations=burn_in + generations + 2))
    for _ in range(burn_in):
        plain_step(run)
    profiler = cProfile.Profile()
    profiler.enable()
    for _ in range(generations):
        plain_step(run)
    profiler.disable()
    stats = pstats.Stats(profiler)
    return {"variant": variant, "generations": generations, **_summary(stats, generations),
            "top": top_functions(stats, generations)}


def service_profile(
    variants: list[str], runs: int, generations: int, initial_digest: str
) -> dict[str, object]:
    """A sweep's coordinator under cProfile: where the service loop's time goes."""
    from bench.processes import ensure_warm, run_coordinator

    ensure_warm(variants, initial_digest)  # a compile must not land in the profile
    with tempfile.TemporaryDirectory(prefix="bfc-bench-profile-") as folder:
        out = Path(folder) / "coordinator.prof"
        result = run_coordinator(
            ["--variant", ",".join(variants), "--runs", str(runs),
             "--generations", str(generations), "--workers", "2"],
            Path(folder), launcher=["-m", "bench.breakdown", "serve", str(out), "--"],
        )
        stats = pstats.Stats(str(out))
    total = int(result["generation_rows"])
    return {"variants": variants, "runs": runs * len(variants), "generations": total,
            "wall_start_to_exit_s": result["wall_start_to_exit_s"],
            **_summary(stats, total), "top": top_functions(stats, total, limit=25)}


def _serve(out: str, arguments: list[str]) -> int:
    """Child: bfc-coordinator under cProfile, from the end of its kernel warm-up (so that
    loading or compiling kernels is not in the profile) to its exit."""
    import bfc.coordinator.warm_up
    from bfc.coordinator.app import commands as cli

    profiler = cProfile.Profile()
    threads: list[cProfile.Profile] = []
    original = bfc.coordinator.warm_up.warm_up

    def profile_new_thread(frame, event, arg):
        threads.append(cProfile.Profile())
        threads[-1].enable()  # replaces this hook in that thread

    def warm_up_then_profile(variants):
        original(variants)
        threading.setprofile(profile_new_thread)
        profiler.enable()

    bfc.coordinator.warm_up.warm_up = warm_up_then_profile
    sys.argv = ["bfc-coordinator", *arguments]
    code = 0
    try:
        cli.main()
    except SystemExit as exit_:
        code = exit_.code if isinstance(exit_.code, int) else 1
    finally:
        profiler.disable()
        threading.setprofile(None)
        stats = pstats.Stats(profiler)
        for thread in threads:
            stats.add(thread)
        stats.dump_stats(out)
    return code


def _compile_child(variant: str) -> dict[str, object]:
    from numba.core import event

    started = time.perf_counter()
    with event.install_recorder("numba:compile") as recorder:
        warm_up([variant], processes=1)  # every compile in this process, so all are recorded
    total = time.perf_counter() - started
    inclusive: dict[str, float] = {}
    exclusive: dict[str, float] = {}
    stack: list[list] = []  # [name, start, seconds spent in nested compiles]
    for stamp, compiled in recorder.buffer:
        dispatcher = compiled.data["dispatcher"]
        name = f"{dispatcher.py_func.__module__}.{dispatcher.__name__}"
        if compiled.is_start:
            stack.append([name, stamp, 0.0])
            continue
        name, begun, nested = stack.pop()
        spent = stamp - begun
        inclusive[name] = inclusive.get(name, 0.0) + spent
        exclusive[name] = exclusive.get(name, 0.0) + spent - nested
        if stack:
            stack[-1][2] += spent
    by_package: dict[str, float] = {}
    for name, seconds in exclusive.items():
        package = ".".join(name.split(".")[:2]) if name.startswith(_PACKAGES) else "numba"
        by_package[package] = by_package.get(package, 0.0) + seconds

    def top(table):
        return dict(sorted(table.items(), key=lambda item: -item[1])[:20])

    return {"variant": variant, "warm_up_s": total, "exclusive_by_module_s": top(by_package),
            "inclusive_s": top(inclusive), "exclusive_s": top(exclusive)}


def compile_times(variant: str = "bidi_ens_td_lambda") -> dict[str, object]:
    """Per-kernel compile seconds of a cold ``warm_up([variant])``, in a child process."""
    import json
    import os
    import subprocess

    from bench.machine import REPO

    with tempfile.TemporaryDirectory(prefix="bfc-bench-numba-") as cache:
        done = subprocess.run(
            [sys.executable, "-m", "bench.breakdown", "compile", variant], cwd=REPO,
            env={**os.environ, "NUMBA_CACHE_DIR": cache}, capture_output=True, text=True,
            check=True, stdin=subprocess.DEVNULL, timeout=900,
        )
    return json.loads(done.stdout.strip().splitlines()[-1])


if __name__ == "__main__":
    if len(sys.argv) >= 4 and sys.argv[1] == "serve" and sys.argv[3] == "--":
        sys.exit(_serve(sys.argv[2], sys.argv[4:]))
    if len(sys.argv) == 3 and sys.argv[1] == "compile":
        import json

        print(json.dumps(_compile_child(sys.argv[2])))
        sys.exit(0)
    sys.exit("usage: python -m bench.breakdown serve OUT.prof -- start ARGS...\n"
             "       python -m bench.breakdown compile VARIANT")
