"""Where a cold start's numba compile time goes, per function (issue 25).

    python -m bench.compile_times                         # bidi_ens_td_lambda, the README's run
    python -m bench.compile_times --variants all --json   # every Table 1 variant, as JSON

A child process on an empty numba cache folder (a fresh temporary ``NUMBA_CACHE_DIR``) runs
:func:`bfc.coordinator.warm_up.warm_up` for the variants, with a listener on numba's
``numba:compile`` events. Each compile's wall and CPU seconds (the compiling thread's
``time.thread_time``: the machine is shared, so wall clock is noisy and CPU is the figure to
compare) are recorded inclusive (with the functions it compiles on the way) and exclusive,
with the number of type signatures each function was compiled for (more than one is a
duplicate specialisation). Also printed: the child's import time and the whole warm-up's wall
and process CPU.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def _child(variants: list[str], group: str | None, processes: int) -> dict[str, object]:
    started_wall, started_cpu = time.perf_counter(), time.process_time()
    from numba.core import event

    from bfc.coordinator import warm_up as warm_up_module

    imported = {"wall_s": time.perf_counter() - started_wall,
                "cpu_s": time.process_time() - started_cpu}
    stack: list[list] = []  # [name, wall start, cpu start, nested wall, nested cpu]
    rows: dict[str, dict[str, float]] = {}

    class Listener(event.Listener):
        def on_start(self, compiled):
            dispatcher = compiled.data["dispatcher"]
            name = f"{dispatcher.py_func.__module__}.{dispatcher.py_func.__qualname__}"
            stack.append([name, time.perf_counter(), time.thread_time(), 0.0, 0.0])

        def on_end(self, compiled):
            name, wall, cpu, nested_wall, nested_cpu = stack.pop()
            wall, cpu = time.perf_counter() - wall, time.thread_time() - cpu
            row = rows.setdefault(name, {"inclusive_wall_s": 0.0, "inclusive_cpu_s": 0.0,
                                         "exclusive_wall_s": 0.0, "exclusive_cpu_s": 0.0,
                                         "signatures": 0, "called_from": []})
            row["inclusive_wall_s"] += wall
            row["inclusive_cpu_s"] += cpu
            row["exclusive_wall_s"] += wall - nested_wall
            row["exclusive_cpu_s"] += cpu - nested_cpu
            row["signatures"] += 1
            row["called_from"].append(stack[-1][0] if stack else "python")
            if stack:
                stack[-1][3] += wall
                stack[-1][4] += cpu

    listener = Listener()
    began_wall, began_cpu = time.perf_counter(), time.process_time()
    with event.install_listener("numba:compile", listener):
        if group is None:
            warm_up_module.warm_up(variants, processes=processes)
        else:
            from bfc.coordinator.kernel_groups import plan

            next(item for item in plan(variants) if item.name == group).compile()
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    total = {"wall_s": time.perf_counter() - began_wall,
             "cpu_s": time.process_time() - began_cpu,
             "child_processes_cpu_s": children.ru_utime + children.ru_stime}
    return {"variants": variants, "group": group, "processes": processes,
            "import": imported, "warm_up": total,
            "functions": dict(sorted(rows.items(),
                                     key=lambda item: -item[1]["exclusive_cpu_s"]))}


def measure(variants: list[str], group: str | None = None, processes: int = 1
            ) -> dict[str, object]:
    """The per-function compile seconds of a cold warm-up of ``variants``, in a child process
    on an empty numba cache folder."""
    with tempfile.TemporaryDirectory(prefix="bfc-compile-times-") as cache:
        command = [sys.executable, "-m", "bench.compile_times", "--child",
                   "--variants", ",".join(variants), "--processes", str(processes)]
        if group is not None:
            command += ["--group", group]
        done = subprocess.run(command, cwd=REPO, env={**os.environ, "NUMBA_CACHE_DIR": cache},
                              capture_output=True, text=True, check=True,
                              stdin=subprocess.DEVNULL, timeout=1800)
    return json.loads(done.stdout.strip().splitlines()[-1])


def table(result: dict[str, object], limit: int = 40) -> str:
    lines = [f"variants: {','.join(result['variants'])}"
             + (f" (group {result['group']})" if result["group"] else ""),
             f"import: {result['import']['wall_s']:.1f} s wall, "
             f"{result['import']['cpu_s']:.1f} s CPU; warm-up on an empty cache: "
             f"{result['warm_up']['wall_s']:.1f} s wall, {result['warm_up']['cpu_s']:.1f} s CPU"
             f" (+ {result['warm_up']['child_processes_cpu_s']:.1f} s in child processes)",
             "",
             "| function | signatures | exclusive CPU s | inclusive CPU s | exclusive wall s |",
             "|---|---:|---:|---:|---:|"]
    functions = result["functions"]
    for name, row in list(functions.items())[:limit]:
        lines.append(f"| `{name}` | {row['signatures']} | {row['exclusive_cpu_s']:.2f} | "
                     f"{row['inclusive_cpu_s']:.2f} | {row['exclusive_wall_s']:.2f} |")
    rest = list(functions.values())[limit:]
    if rest:
        lines.append(f"| ({len(rest)} more) | {sum(r['signatures'] for r in rest)} | "
                     f"{sum(r['exclusive_cpu_s'] for r in rest):.2f} | | "
                     f"{sum(r['exclusive_wall_s'] for r in rest):.2f} |")
    lines.append(f"| **all compiles** | {sum(r['signatures'] for r in functions.values())} | "
                 f"{sum(r['exclusive_cpu_s'] for r in functions.values()):.2f} | | "
                 f"{sum(r['exclusive_wall_s'] for r in functions.values()):.2f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.compile_times", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--variants", default="bidi_ens_td_lambda",
                        help="comma-separated variant names, 'all' or 'extended'")
    parser.add_argument("--group", help="compile one kernel group only (sampling, fit, "
                        "cem, critics:VARIANT, rollout: coordinator/kernel_groups.py)")
    parser.add_argument("--processes", type=int, default=1,
                        help="compiling processes (1: every compile in the child, so the "
                        "table is complete; 2: warm_up's parallel compile, timed only)")
    parser.add_argument("--json", action="store_true", help="print the JSON instead")
    parser.add_argument("--limit", type=int, default=40, help="table rows")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    from bfc.coordinator.critics.variant_lists import parse_variants

    variants = parse_variants([args.variants])
    if args.child:
        print(json.dumps(_child(variants, args.group, args.processes)))
        return 0
    result = measure(variants, args.group, args.processes)
    print(json.dumps(result, indent=1) if args.json else table(result, args.limit))
    return 0


if __name__ == "__main__":
    sys.exit(main())
