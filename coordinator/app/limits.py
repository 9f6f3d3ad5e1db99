"""How big an experiment may be, and which seeds it may use, checked before anything is built
or created (``bfc-coordinator start``, coordinator/app/experiment_file.py).

- **Runs.** An experiment makes (the product of its grid's factors: lists and links) x (its
  variants) x (``runs`` seeds) runs. That count is computed from the factors' lengths, never
  by listing the runs, and must be at most ``max_runs`` (``--max-runs``, or ``max_runs`` in
  the experiment file's ``[service]`` table; :data:`DEFAULT_MAX_RUNS` by default): a typo
  such as ``--runs 1000000000`` or a grid of millions of points is one line naming the count,
  not a process that grows until the machine swaps. ``--print-config`` prints the count
  instead of refusing.
- **Seeds.** A run's seed is stored as an SQLite integer (signed, 64 bits), so every seed of
  the experiment, ``seed`` .. ``seed + runs - 1`` for each ``seed`` (or each of a [grid]'s),
  must lie in [0, 2^63).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from bfc.coordinator.critics import paper_variant_names, variant_names

#: runs an experiment may make unless told otherwise (--max-runs, [service] max_runs)
DEFAULT_MAX_RUNS = 100_000
#: seeds are below this: SQLite's integers are signed 64-bit
SEED_LIMIT = 2**63


@dataclass(frozen=True)
class Size:
    """How many runs an experiment makes: points x variants x seeds (at most: a run asked
    for twice, by repeated grid values, is made once)."""

    points: int  #: grid points, the variant's values aside
    variants: int  #: variants over every point (a [grid] of variants: their sum)
    seeds: int  #: runs per variant and point

    @property
    def runs(self) -> int:
        return self.points * self.variants * self.seeds

    def describe(self) -> str:
        parts = [counted(self.variants, "variant"), counted(self.seeds, "seed")]
        if self.points > 1:
            parts.insert(0, counted(self.points, "grid point"))
        return " x ".join(parts)


def counted(number: int, thing: str) -> str:
    """``1 run``, ``3,000,000 runs``."""
    return f"{number:,} {thing}{'' if number == 1 else 's'}"


def _variant_count(value: Any) -> int:
    """The distinct variants of a ``variant`` value: a name, a comma-separated list, a list
    of them; ``all`` and ``extended`` stand for their sets."""
    sets = {"all": paper_variant_names(), "extended": variant_names()}
    items = [value] if isinstance(value, str) else list(value or [])
    names = set()
    for item in items:
        for name in (part.strip() for part in str(item).split(",")):
            if name:
                names.update(sets.get(name, [name]))
    return max(1, len(names))


def factor_keys(name: str) -> list[str]:
    """The keys of a [grid] factor: ``"cem.population,cem.reinserted"`` names two, linked
    (coordinator/app/experiment_grid.py)."""
    return [key.strip() for key in name.split(",")]


def column(grid: dict[str, list], key: str) -> list | None:
    """The values ``key`` takes over the grid's points (None if the grid does not sweep it)."""
    for name, values in grid.items():
        keys = factor_keys(name)
        if key in keys:
            index = keys.index(key)
            return list(values) if len(keys) == 1 else [point[index] for point in values]
    return None


def size(settings: dict[str, Any], grid: dict[str, list]) -> Size:
    """The experiment's :class:`Size`, from the lengths of the grid's factors (a list or a
    link each; the factor that sweeps ``variant`` counts the variants of its points)."""
    variant_column = column(grid, "variant")
    points = math.prod(len(values) for name, values in grid.items()
                       if "variant" not in factor_keys(name))
    if variant_column is not None:
        variants = sum(_variant_count(value) for value in variant_column)
    else:
        variants = _variant_count(settings["variant"])
    return Size(points, variants, max(0, settings["runs"]))


def max_runs_problem(settings: dict[str, Any]) -> str | None:
    limit = settings["service.max_runs"]
    return None if limit >= 1 else f"service.max_runs must be at least 1, got {limit}"


def too_many_runs(found: Size, limit: int) -> str | None:
    """The one-line error of an experiment over ``limit`` runs, or None."""
    if found.runs <= limit:
        return None
    return (f"the experiment would make {counted(found.runs, 'run')} ({found.describe()}), "
            f"more than the limit of {limit:,}; to allow it, give --max-runs {found.runs} (or "
            "max_runs in the experiment file's [service] table)")


def size_comment(found: Size, limit: int) -> str:
    """``--print-config``'s comment line on how many runs the experiment makes."""
    line = f"# {counted(found.runs, 'run')}: {found.describe()}"
    if found.runs > limit:
        line += (f"; over max_runs ({limit:,}), so start refuses it (--max-runs "
                 f"{found.runs} allows it; its grid points were not checked one by one)")
    return line


def seed_problem(settings: dict[str, Any], grid: dict[str, list]) -> str | None:
    """The one-line error of a seed outside [0, 2^63) (``seed + runs - 1`` included), or
    None. Seeds below 0 are left to the usual check (``seed must be at least 0``)."""
    runs = max(1, settings["runs"])
    swept_seeds = column(grid, "seed")
    swept = swept_seeds is not None
    seeds = [value for value in swept_seeds if isinstance(value, int)] if swept else [
        settings["seed"]]
    highest = max(seeds, default=0)
    if highest + runs - 1 < SEED_LIMIT:
        return None
    where = "the [grid]'s largest seed" if swept else "seed"
    if highest >= SEED_LIMIT:
        return (f"{where} must be below 2^63 = {SEED_LIMIT} (seeds are stored as signed "
                f"64-bit integers), got {highest}")
    return (f"{where} + runs - 1 must be below 2^63 = {SEED_LIMIT} (seeds are stored as "
            f"signed 64-bit integers): seed {highest} with {counted(runs, 'run')} reaches "
            f"{highest + runs - 1}; lower the seed or the runs")
