"""Values that must agree with each other, checked at every point of an experiment before the
parameters' own checks (common/parameters.py), so that an impossible combination is one line
that names the fix (README "Your own experiments", docs/method.md §7):

    cem.reinserted (37) must be at most cem.population (30); set cem.reinserted (or leave it
    unset: 3 * cem.population // 4), or link them in the grid: "cem.population,cem.reinserted"
    = [[30, 22], [50, 37]]

The fix depends on where the two values come from: both set (lower one), one swept by the grid
(link them), both in one link (change that point), or only the bounded one swept.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from bfc.common.parameters import DEFAULT_CEM, DERIVED, DerivedField
from bfc.coordinator.app.experiment_grid import swept
from bfc.coordinator.app.experiment_keys import ExperimentFileError
from bfc.coordinator.app.limits import factor_keys


@dataclass(frozen=True)
class Bound:
    """``key`` must be at most ``bound``; ``example(value, bound's value)`` is a value of
    ``key`` that fits, for the fix an error names."""

    key: str
    bound: str
    example: Callable[[int, int], int]


def _elites_for(elites: int, population: int) -> int:
    """The defaults' share (25 of 50), an example only: the method fixes no share (§2.2)."""
    return max(1, population * DEFAULT_CEM.elites // DEFAULT_CEM.population)


BOUNDS = (
    Bound("cem.elites", "cem.population", _elites_for),
    Bound("cem.reinserted", "cem.population", lambda value, population: min(value, population)),
    Bound("domain.coupling", "domain.rovers", lambda value, rovers: min(value, rovers)),
)


def check(settings: Mapping[str, Any], grid: Mapping[str, list],
          derived: Mapping[str, DerivedField]) -> None:
    """ExperimentFileError naming the fix if ``settings`` (one point's values) break a bound.
    ``grid`` is the experiment's grid, ``derived`` the keys it derived (key -> its rule)."""
    for bound in BOUNDS:
        value, limit = settings[bound.key], settings[bound.bound]
        if not (isinstance(value, int) and isinstance(limit, int)) or value <= limit:
            continue  # a wrong type is the type check's to report
        head = f"{bound.key} ({value}) must be at most {bound.bound} ({limit})"
        raise ExperimentFileError(f"{head}; {_fix(bound, settings, grid, derived)}")


def _fix(bound: Bound, settings: Mapping[str, Any], grid: Mapping[str, list],
         derived: Mapping[str, DerivedField]) -> str:
    factors = swept(grid)
    key_factor, limit_factor = factors.get(bound.key), factors.get(bound.bound)
    limit = settings[bound.bound]
    rule = _rule_of(bound.key)
    unset = f" (or leave it unset: {rule.formula})" if rule is not None else ""
    if key_factor is not None and key_factor == limit_factor:
        return (f"give this point of the [grid]'s {json.dumps(key_factor)} a {bound.key} of at "
                f"most {limit}, e.g. {_example(bound, settings[bound.key], limit)}")
    if limit_factor is not None:
        link = _link(bound, settings, grid, limit_factor, derived)
        if key_factor is None:
            return f"set {bound.key}{unset}, or link them in the grid: {link}"
        return (f"sweep {bound.key} in a link with {bound.bound}, not in its own list: {link}")
    if key_factor is not None:
        return f"sweep {bound.key} in [grid] {json.dumps(key_factor)} up to {limit} only"
    if rule is not None:
        return (f"set {bound.key} to at most {limit}, or leave it unset: {rule.formula} = "
                f"{rule.rule(limit)} (docs/method.md {rule.method_section})")
    return f"set {bound.key} to at most {limit}"


def _link(bound: Bound, settings: Mapping[str, Any], grid: Mapping[str, list], factor: str,
          derived: Mapping[str, DerivedField]) -> str:
    """The link of ``bound``'s two keys (with the others of the factor sweeping the bound, but
    those it derived), a value that fits at each point: ``"a,b" = [[30, 22], [50, 37]]``."""
    keys = factor_keys(factor)
    kept = [index for index, key in enumerate(keys) if key not in derived]
    limit_index = keys.index(bound.bound)
    rows = []
    for point in grid[factor]:
        values = point if len(keys) > 1 else [point]
        fitting = _example(bound, settings[bound.key], values[limit_index])
        rows.append([values[index] for index in kept] + [fitting])
    name = ",".join([keys[index] for index in kept] + [bound.key])
    return f"{json.dumps(name)} = {json.dumps(rows)}"


def _example(bound: Bound, value: int, limit: int) -> int:
    rule = _rule_of(bound.key)
    if rule is not None and rule.source_key == bound.bound:
        return rule.rule(limit)
    return bound.example(value, limit)


def _rule_of(key: str) -> DerivedField | None:
    return next((field for field in DERIVED if field.key == key), None)
