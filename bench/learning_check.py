"""Learning check of the critics issue: every variant, 1000 generations, 3 seeds.

Runs ``bfc-coordinator start --variant all --runs 3 --generations 1000`` (unless --db already
holds such runs and --reuse is given), then prints, per variant, the mean logged score over
generations 750..999 across its runs, with a 95 % half-width and the difference to no_critic.

    python -m bench.learning_check --db bench/out/learning.db [--runs 3] [--generations 1000]
"""

from __future__ import annotations

import argparse
import json
import math
import sqlite3
import subprocess
import sys
import time
from pathlib import Path


def window_scores(db: Path, first: int, last: int) -> dict[str, list[float]]:
    connection = sqlite3.connect(db)
    try:
        rows = connection.execute(
            "select runs.variant, runs.id, avg(g.score) from generations g "
            "join runs on runs.id = g.run_id where runs.status = 'completed' "
            "and g.generation between ? and ? group by runs.id order by runs.id",
            (first, last),
        ).fetchall()
    finally:
        connection.close()
    scores: dict[str, list[float]] = {}
    for variant, _, score in rows:
        scores.setdefault(variant, []).append(float(score))
    return scores


def summary(values: list[float]) -> tuple[float, float]:
    mean = sum(values) / len(values)
    if len(values) < 2:
        return mean, math.nan
    sd = math.sqrt(sum((v - mean) ** 2 for v in values) / (len(values) - 1))
    return mean, 1.96 * sd / math.sqrt(len(values))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--db", type=Path, default=Path("bench/out/learning.db"))
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--generations", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--reuse", action="store_true", help="only summarise --db")
    parser.add_argument("--json", type=Path, help="also write the summary here")
    arguments = parser.parse_args()
    wall = None
    if not arguments.reuse:
        arguments.db.parent.mkdir(parents=True, exist_ok=True)
        started = time.monotonic()
        subprocess.run(
            [sys.executable, "-m", "bfc.coordinator.app", "start", "--variant", "all",
             "--runs", str(arguments.runs), "--generations", str(arguments.generations),
             "--seed", str(arguments.seed), "--db", str(arguments.db), "--quiet",
             "--listen", "tcp/127.0.0.1:7461"],
            check=True,
        )
        wall = time.monotonic() - started
    last = arguments.generations - 1
    first = max(0, arguments.generations - 250)
    scores = window_scores(arguments.db, first, last)
    baseline = summary(scores["no_critic"])[0] if "no_critic" in scores else math.nan
    from bfc.coordinator.critics import variant_names

    table = []
    print(f"mean logged score over generations {first}..{last} "
          f"({arguments.runs} seeds per variant; ± 1.96 SE)")
    print(f"{'variant':22s} {'runs':>4s} {'score':>15s} {'- no_critic':>12s}")
    for name in variant_names():
        if name not in scores:
            continue
        mean, half = summary(scores[name])
        table.append({"variant": name, "runs": len(scores[name]), "mean": mean,
                      "ci95": half, "minus_no_critic": mean - baseline,
                      "per_run": scores[name]})
        print(f"{name:22s} {len(scores[name]):4d} {mean:8.3f} ± {half:5.3f} "
              f"{mean - baseline:+12.3f}")
    if wall is not None:
        print(f"wall time {wall:.0f} s")
    if arguments.json:
        arguments.json.write_text(json.dumps(
            {"window": [first, last], "wall_seconds": wall, "rows": table}, indent=2))


if __name__ == "__main__":
    main()
