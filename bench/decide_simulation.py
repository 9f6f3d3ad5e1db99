"""The decision rule of studies that decide their seeds, simulated (docs/method.md §9).

Simulated studies of paired differences (Delta / sigma plus noise of SD 1) follow a study's
schedule, 3 seeds and 2 more a round up to 10 (rounds 3, 5, 7, 9, 10), with the default rule
(alpha 0.05, min_effect 0, effect_size 1), and stop at the first decided round. Printed per
case: the fraction of studies decided wrongly with its simulation standard error, the
fraction decided by 10 seeds, the median and mean seeds a study used (10 if undecided), and
where the studies stopped; then the same with a look at every n up to 200 seeds. The
simulation is tests/results/test_sequences_simulation.py's (the tests assert on it).

    .venv/bin/python bench/decide_simulation.py [--studies 4000] [--seed 0]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

if __package__ in (None, ""):  # run as a file: the repository's root holds bench and tests
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np

from bench.machine import machine_info
from bfc.coordinator.results.sequences import DecideRule, radius_multiplier
from tests.results.test_sequences_simulation import (
    LONG_HORIZON,
    NOISES,
    SCHEDULE,
    simulate,
    t_interval_multiplier,
)

DIFFERENCES = (0.0, 0.5, 1.0, 2.0, 4.0)
#: the non-normal noises, simulated with no difference and with Delta / sigma = 1
NON_NORMAL = ("t, 3 df", "two modes", "lognormal, skew 1.75", "lognormal, skew 6.18")


def cases() -> list[tuple[str, float, str]]:
    """(noise, Delta / sigma, multiplier) for every row."""
    rows = [("normal", difference, "sequence") for difference in DIFFERENCES]
    rows += [(noise, difference, "sequence") for noise in NON_NORMAL for difference in (0.0, 1.0)]
    return rows + [("normal", 0.0, "fixed-n t (wrong)")]


def row(noise: str, difference: float, multiplier: str, rounds: list[int], studies: int,
        seed: int) -> list[str]:
    radius = t_interval_multiplier if multiplier.startswith("fixed") else radius_multiplier
    outcome = simulate(difference, rounds, DecideRule(), NOISES[noise], studies, seed, radius)
    rate, error = outcome.wrong_rate()
    decided, pairs = outcome.decided, outcome.pairs
    by_ten = float((decided & (pairs <= 10)).mean())
    cells = [noise, f"{difference:g}", multiplier, f"{rate:.4f} ± {error:.4f}",
             f"{by_ten:.3f}", f"{np.median(pairs):g}", f"{pairs.mean():.2f}"]
    if rounds == SCHEDULE:
        cells.append(" / ".join(f"{(pairs == n).mean() * 100:.0f}" for n in rounds))
    else:
        cells.append(f"{decided.mean():.3f}")
    return cells


def table(header: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(cells[column]) for cells in [header, *rows])
              for column in range(len(header))]
    lines = [" | ".join(cell.ljust(width) for cell, width in zip(cells, widths, strict=True))
             for cells in [header, *rows]]
    lines.insert(1, "-+-".join("-" * width for width in widths))
    return "\n".join(lines)


def main(arguments: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--studies", type=int, default=4000, help="studies per case (4000)")
    parser.add_argument("--seed", type=int, default=0, help="the simulation's RNG seed (0)")
    options = parser.parse_args(arguments)
    if options.studies < 100:
        print("error: --studies must be at least 100 (the default is 4000)", file=sys.stderr)
        return 2
    info = machine_info()
    print(f"{info['date']}, {info['cpu_model']} ({info['nproc']} cores), "
          f"Python {info['python']}, numpy {info['numpy']}, git {str(info['git_commit'])[:7]}"
          f"{' (dirty)' if info['git_dirty'] else ''}, load {info['loadavg_start'][0]:.2f}")
    print(f"{options.studies} studies a case, alpha 0.05, min_effect 0, effect_size 1, "
          f"seed {options.seed}; Delta/sigma is the true difference over the noise's SD\n")
    start = time.perf_counter()
    header = ["noise", "Delta/sigma", "radius", "wrong ± SE", "decided by 10", "median seeds",
              "mean seeds"]
    print(f"Schedule {SCHEDULE} (seeds 3, then 2 a round up to 10):")
    print(table(header + ["% stopped at " + "/".join(map(str, SCHEDULE))],
                [row(*case, SCHEDULE, options.studies, options.seed) for case in cases()]))
    print(f"\nA look at every n from 2 to {LONG_HORIZON[-1]}:")
    print(table(header + ["decided by 200"],
                [row(*case, LONG_HORIZON, options.studies, options.seed) for case in cases()]))
    print(f"\n{time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
