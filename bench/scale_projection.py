"""The scale model, projected from the simulation's figures (bench/scale_simulation.py).

    python -m bench.scale_projection bench/out/scale_simulation.json [--cpu-ms 4.25]

From the simulation's largest N it takes the first coordinator's unit costs, each measured on
the real service: CPU per row taken in (report checks, SQLite rows), CPU per report message
(decoding, Zenoh, the loop) beyond its rows, CPU and loop wall time per checkpoint byte
(decoding and checking a checkpoint, writing it to SQLite), and the verifier's CPU outside the
kernels per span. With a member of ``--member-cores`` cores using ``--efficiency`` of them
at ``--cpu-ms`` of CPU per generation (Table 1: 2,805 s of CPU for 660,000 generations, issue
25), holding 4 runs per core with checkpoints of ``--checkpoint-mb`` every 300 s, it gives for
M members the first coordinator's load on each of its four limits:

- **rows/s**: the CPU of taking rows in, against one core (the loop's thread and the GIL);
- **members**: the reports' fixed CPU (2 a second per member, the flush interval);
- **checkpoint bytes/s**: checking and writing checkpoints, CPU and the loop's wall time;
- **the SQLite writer**: its wall time on the loop's thread (rows and checkpoints);
- and **verification**: one thread computes again 1 in 40 of the member spans (after each
  member's first 2, all computed again) at ``--check-ratio`` of their CPU
  (bench/member_checks.py).

Prints a table and each limit's member count where it reaches one core (or one loop).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

FLUSHES_PER_SECOND = 2.0  #: a member's reports a second (ServiceSettings.flush_seconds)
CHECKPOINT_SECONDS = 300.0  #: the default --checkpoint-seconds
CHECK_FRACTION = 1 / 40  #: span_checks.CHECK_FRACTION


def unit_costs(results: dict, key: str) -> dict[str, float]:
    """Seconds per unit: per row from the absorb measurement (the real report checks and
    SQLite writes at 10,000 rows a flush), the rest from the simulation of ``key`` members."""
    figures, absorb = results["by_members"][key], results["absorb"]
    rows = max(1.0, figures["rows"])
    reports = max(1.0, figures["reports"])
    # checkpoints are few in a window: their costs are pooled over every N
    every = list(results["by_members"].values())
    state_bytes = sum(one["checkpoint_bytes_per_s"] * one["window_s"] for one in every)
    if state_bytes <= 0:
        raise SystemExit("error: no checkpoint reached the first coordinator in any window; "
                         "run the simulation with a longer --window or a smaller "
                         "--checkpoint-seconds")
    state_cpu = sum(one["accept_with_state_cpu_s"] + one["sqlite_write_with_state_cpu_s"]
                    for one in every)
    state_wall = sum(one["accept_with_state_wall_s"] + one["sqlite_write_with_state_wall_s"]
                     for one in every)
    state_sqlite_wall = sum(one["sqlite_write_with_state_wall_s"] for one in every)
    own_state_cpu = figures["accept_with_state_cpu_s"] + figures["sqlite_write_with_state_cpu_s"]
    row_cpu = absorb["us_per_row"] / 1e6
    sqlite_row = absorb["sqlite_us_per_row"] / 1e6
    flushes = max(1.0, figures["sqlite_write_rows_only_calls"])
    flush_wall = max(0.0, figures["sqlite_write_rows_only_wall_s"] / flushes
                     - sqlite_row * rows / (flushes + figures["sqlite_write_with_state_calls"]))
    verify = figures.get("verify_cpu_s", 0.0)
    # what is left of the process's CPU: the reports' decoding, Zenoh's threads, the loop
    rest = (figures["first_cpu_s"] - verify - own_state_cpu - figures["accept_rows_only_cpu_s"]
            - figures["sqlite_write_rows_only_cpu_s"] - figures["lease_handling_cpu_s"])
    return {"row_cpu_s": row_cpu, "sqlite_wall_s_per_row": sqlite_row,
            "flush_fixed_wall_s": flush_wall,
            "report_cpu_s": max(0.0, rest) / reports,
            "state_byte_cpu_s": state_cpu / state_bytes,
            "state_byte_loop_wall_s": state_wall / state_bytes,
            "sqlite_wall_s_per_state_byte": state_sqlite_wall / state_bytes,
            "verify_cpu_s_per_span": (figures.get("verify_cpu_ms_per_span") or 0.0) / 1e3}


def load(members: int, units: dict[str, float], cpu_ms: float, member_cores: int,
         efficiency: float, checkpoint_mb: float, check_ratio: float,
         study_runs: int | None) -> dict[str, float]:
    """The first coordinator's load (core-seconds, or loop seconds, per second) at
    ``members`` members, by limit."""
    rows = members * member_cores * efficiency / (cpu_ms / 1e3)
    held = members * member_cores * 4
    if study_runs is not None:
        held = min(held, study_runs)
    state_bytes = held * checkpoint_mb * 1e6 / CHECKPOINT_SECONDS
    reports = members * FLUSHES_PER_SECOND
    flushes = FLUSHES_PER_SECOND  # the loop's own flush interval, whatever the members
    return {
        "rows_per_s": rows,
        "checkpoint_mb_per_s": state_bytes / 1e6,
        "rows_cpu": rows * units["row_cpu_s"],
        "members_cpu": reports * units["report_cpu_s"],
        "checkpoints_cpu": state_bytes * units["state_byte_cpu_s"],
        "sqlite_loop_wall": flushes * units["flush_fixed_wall_s"]
        + rows * units["sqlite_wall_s_per_row"]
        + state_bytes * units["sqlite_wall_s_per_state_byte"],
        "first_cpu": rows * units["row_cpu_s"] + reports * units["report_cpu_s"]
        + state_bytes * units["state_byte_cpu_s"],
        "loop_wall": flushes * units["flush_fixed_wall_s"] + rows * units["row_cpu_s"]
        + reports * units["report_cpu_s"] + state_bytes * units["state_byte_loop_wall_s"],
        # one thread: the share of the member cores computed again, after probation
        "verifier_thread": members * member_cores * efficiency * CHECK_FRACTION * check_ratio,
    }


def table_1_seconds(members: int, cpu_ms: float, member_cores: int, efficiency: float,
                    check_ratio: float, span_generations: int,
                    generations: int = 660_000) -> tuple[float, float]:
    """(compute, verification) seconds of Table 1 on ``members`` members: its generations over
    their cores, and what the one verifier thread must compute again before the experiment
    ends: every member's first 2 spans (of ``span_generations``), then 1 in 40 of the rest."""
    compute = generations * cpu_ms / 1e3 / (members * member_cores * efficiency)
    probation = min(generations, members * 2 * span_generations)
    checked = probation + (generations - probation) * CHECK_FRACTION
    return compute, checked * cpu_ms / 1e3 * check_ratio


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.scale_projection", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("results", type=Path)
    parser.add_argument("--members-figures", default=None,
                        help="which N's unit costs to use (default: the largest)")
    parser.add_argument("--cpu-ms", type=float, default=4.25)
    parser.add_argument("--member-cores", type=int, default=6)
    parser.add_argument("--efficiency", type=float, default=0.9)
    parser.add_argument("--checkpoint-mb", type=float, default=7.85)
    parser.add_argument("--check-ratio", type=float, default=1.25)
    parser.add_argument("--study-runs", type=int, default=None)
    parser.add_argument("--span-generations", type=int, default=4900,
                        help="a member's span in generations (Table 1: about 4,900 of a "
                             "run's 6000 before its first 300-s checkpoint)")
    arguments = parser.parse_args()
    results = json.loads(arguments.results.read_text())
    key = arguments.members_figures or max(results["by_members"], key=int)
    units = unit_costs(results, key)
    print(json.dumps({"unit_costs_from_members": key,
                      **{name: f"{value * 1e6:.3f} us" for name, value in units.items()}},
                     indent=1))
    limits = ("rows_cpu", "members_cpu", "checkpoints_cpu", "sqlite_loop_wall", "first_cpu",
              "loop_wall", "verifier_thread")
    print("| members | cores | rows/s | checkpoint MB/s | " + " | ".join(limits)
          + " | Table 1 compute s | Table 1 verification s |")
    print("|" + "---:|" * (6 + len(limits)))
    for members in (1, 4, 16, 64, 128, 256):
        figures = load(members, units, arguments.cpu_ms, arguments.member_cores,
                       arguments.efficiency, arguments.checkpoint_mb, arguments.check_ratio,
                       arguments.study_runs)
        print(f"| {members} | {members * arguments.member_cores} | "
              f"{figures['rows_per_s']:,.0f} | {figures['checkpoint_mb_per_s']:.1f} | "
              + " | ".join(f"{figures[name]:.3f}" for name in limits)
              + " | {:,.0f} | {:,.0f} |".format(*table_1_seconds(
                  members, arguments.cpu_ms, arguments.member_cores, arguments.efficiency,
                  arguments.check_ratio, arguments.span_generations)))
    for name in limits:
        print(f"{name}: one core (or one loop) at about "
              f"{saturating_members(name, units, arguments)} members")


def saturating_members(name: str, units: dict[str, float], arguments) -> str:
    """The fewest members at which limit ``name`` reaches 1 (one core, one loop)."""
    for members in range(1, 100_000):
        if load(members, units, arguments.cpu_ms, arguments.member_cores, arguments.efficiency,
                 arguments.checkpoint_mb, arguments.check_ratio,
                 arguments.study_runs)[name] >= 1.0:
            return str(members)
    return "more than 100,000"


if __name__ == "__main__":
    main()
