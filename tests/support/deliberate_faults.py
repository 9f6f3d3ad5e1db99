"""Does the suite still catch bugs? Plant one deliberate fault at a time in the source, run a
suite against it, and say which test caught it (or that none did).

    python -m tests.support.deliberate_faults                 # every fault, both suites
    python -m tests.support.deliberate_faults --suite fast    # only pytest -m "not slow"
    python -m tests.support.deliberate_faults --fault lambda_schedule_off_by_one

Each fault is a one-line change to a file of the working tree, which is put back (with
``git checkout``) when its runs end, also on Ctrl-C; a file with uncommitted changes is
refused. pytest runs with ``-x``, so a caught fault costs only the time to its first failure.
The fault's file is compiled again by numba (its kernels' cache is stale), so allow a minute
or so for each fault on top of the suite's time.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class Fault:
    name: str
    path: str
    before: str
    after: str
    what: str


FAULTS = (
    Fault("lambda_schedule_off_by_one", "coordinator/critics/schedules.py",
          "return constant / (constant + generation)",
          "return constant / (constant + generation + 1)",
          "TD(lambda)'s schedule is one generation late: c / (c + g + 1)"),
    Fault("swapped_critic_target", "coordinator/critics/ensemble_generation_kernels.py",
          "    if reverse:\n        for t in range(1, steps):",
          "    if not reverse:\n        for t in range(1, steps):",
          "the ensemble critics' forward and reverse lambda-return targets are swapped"),
    Fault("resume_skips_a_step", "coordinator/store/checkpoint.py",
          'step=int(body["step"]),', 'step=int(body["step"]) + 1,',
          "a run loaded from its checkpoint continues one step late (a row lost on resume)"),
    Fault("lease_token_not_checked", "coordinator/service/scheduler.py",
          "return (lease is not None and lease.worker_id == worker_id\n"
          "                and secrets.compare_digest(lease.token, token))",
          "return lease is not None and lease.worker_id == worker_id",
          "a result counts without its lease token"),
    Fault("wrong_elites", "coordinator/science/cem.py",
          "members[rover, rank] = order[rover, ranking[rank]]",
          "members[rover, rank] = order[rover, ranking[rank + 1]]",
          "the CEM fits the teams ranked 2nd to 26th instead of the best 25"),
    Fault("interval_degrees_of_freedom", "coordinator/results/statistics.py",
          "return float(stats.t.ppf(0.975, n - 1))", "return float(stats.t.ppf(0.975, n))",
          "the 95 % t interval uses n instead of n - 1 degrees of freedom"),
)

SUITES = {"fast": ["-m", "not slow"], "whole": ["-n", "auto"]}


def plant(fault: Fault) -> None:
    path = ROOT / fault.path
    dirty = subprocess.run(["git", "-C", str(ROOT), "diff", "--quiet", "--", fault.path])
    if dirty.returncode != 0:
        raise SystemExit(f"error: {fault.path} has uncommitted changes; commit or stash them")
    text = path.read_text()
    if text.count(fault.before) != 1:
        raise SystemExit(f"error: fault {fault.name}: its line is not in {fault.path} once "
                         "(the code moved: update tests/support/deliberate_faults.py)")
    path.write_text(text.replace(fault.before, fault.after))


def restore(fault: Fault) -> None:
    subprocess.run(["git", "-C", str(ROOT), "checkout", "--", fault.path], check=True)


def run_suite(suite: str) -> tuple[bool, str, float]:
    """(caught, the first failing test or '', seconds)."""
    began = time.monotonic()
    done = subprocess.run(
        [sys.executable, "-m", "pytest", "-x", "-q", "-rfE", "-p", "no:cacheprovider",
         *SUITES[suite]], cwd=ROOT, capture_output=True, text=True)
    failed = [line.split(" ", 1)[1].split(" - ")[0] for line in done.stdout.splitlines()
              if line.startswith(("FAILED ", "ERROR "))]
    return done.returncode != 0, failed[0] if failed else "", time.monotonic() - began


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--suite", choices=["fast", "whole", "both"], default="both")
    parser.add_argument("--fault", action="append", choices=[f.name for f in FAULTS])
    options = parser.parse_args()
    suites = ["fast", "whole"] if options.suite == "both" else [options.suite]
    chosen = [f for f in FAULTS if not options.fault or f.name in options.fault]
    print("| fault | what it breaks | " + " | ".join(f"{s} suite" for s in suites) + " |")
    print("|---|---|" + "---|" * len(suites))
    for fault in chosen:
        plant(fault)
        try:
            cells = []
            for suite in suites:
                caught, test, seconds = run_suite(suite)
                cells.append(f"caught by `{test}` ({seconds:.0f} s)" if caught
                             else f"**missed** ({seconds:.0f} s)")
        finally:
            restore(fault)
        print(f"| {fault.name} | {fault.what} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
