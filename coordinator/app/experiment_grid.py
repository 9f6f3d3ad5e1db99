"""An experiment file's ``[grid]``: the factors whose product, times the seeds, is the
experiment's runs (README "Your own experiments", docs/method.md §7).

Three forms, in any mix; each is one factor of the product:

    [grid]
    "domain.coupling" = [1, 2, 3]                           # a list: one value per point
    "cem.population,cem.reinserted" = [[30, 22], [50, 37]]  # linked: one tuple per point

    [[grid.zip]]                                            # linked too: one table per point
    "cem.population" = 30
    "cem.reinserted" = 22
    [[grid.zip]]
    "cem.population" = 50
    "cem.reinserted" = 37

The checked grid is one dict: a factor's name (its keys joined by commas) -> its points (a
value each for one key, a list in the keys' order for several). ``[[grid.zip]]`` becomes the
linked factor of its tables' keys, so a printed grid reads back as the same experiment. A key
is swept once: in one list, one link, or the zip tables.
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Iterator, Mapping
from typing import Any

from bfc.coordinator.app.experiment_keys import (
    DEFAULTS,
    SECTIONS,
    ExperimentFileError,
    check_type,
    stored,
    sweepable,
    unknown,
)
from bfc.coordinator.app.limits import factor_keys

#: the [grid] key of the array of linked tables
ZIP = "zip"
ZIP_LABEL = "[[grid.zip]]"


def normalized(raw: Any, where: str = "the experiment file") -> dict[str, list]:
    """The checked grid of a ``[grid]`` table (or of a grid already checked: the same grid).
    An unknown key is named with the nearest valid one; a key that cannot be swept, a key
    swept twice, an empty list, a tuple of the wrong length and a value of the wrong type are
    each one line of ExperimentFileError."""
    if not isinstance(raw, dict):
        raise ExperimentFileError(f"[grid] in {where} must be a table of lists")
    grid: dict[str, list] = {}
    owners: dict[str, str] = {}  # key -> the factor that sweeps it, as the file wrote it
    for name, values in raw.items():
        if name == ZIP:
            name, values = _zip_factor(values)
            _add(grid, owners, name, values, ZIP_LABEL, "table")
        elif name in SECTIONS and isinstance(values, dict):  # cem.population = [..] unquoted
            for field, items in values.items():
                _add(grid, owners, f"{name}.{field}", items, f"[grid] \"{name}.{field}\"")
        else:
            _add(grid, owners, name, values, f"[grid] {json.dumps(name)}")
    return grid


def _add(grid: dict[str, list], owners: dict[str, str], name: str, values: Any,
         label: str, unit: str = "value") -> None:
    """Check the factor ``name`` (``label`` in errors; its points are each a ``unit``) and
    add it to ``grid``, its keys to ``owners``."""
    keys = factor_keys(name)
    for key in keys:
        if not sweepable(key):
            if key in DEFAULTS:
                raise ExperimentFileError(f"[grid] cannot sweep {key!r}; it sweeps the "
                                          "experiment's keys and the parameters")
            raise unknown(key, "in " + (label if len(keys) > 1 or label == ZIP_LABEL
                                        else "[grid]"))
        if keys.count(key) > 1:
            raise ExperimentFileError(f"{label} names {key} twice; name each key once")
        if key in owners:
            raise ExperimentFileError(
                f"[grid] sweeps {key} twice, in {owners[key]} and in {label}; sweep each key "
                "once: in one list, one link or the [[grid.zip]] tables")
    for key in keys:
        owners[key] = label
    if len(keys) == 1:
        if not isinstance(values, list) or not values:
            raise ExperimentFileError(f"{label} must be a non-empty list, got {values!r}")
        for number, value in enumerate(values, 1):
            _check(keys[0], value, f"{label} {unit} {number}")
        grid[keys[0]] = [stored(keys[0], value) for value in values]
        return
    unit = "point" if unit == "value" else unit
    example = "[[30, 22], [50, 37]]" if len(keys) == 2 else "[[...], [...]]"
    if not isinstance(values, list) or not values:
        raise ExperimentFileError(
            f"{label} must be a non-empty list of points, each a list of {len(keys)} values "
            f"({', '.join(keys)}), e.g. {example}; got {values!r}")
    points = []
    for number, point in enumerate(values, 1):
        if not isinstance(point, list) or len(point) != len(keys):
            count = (f"{len(point)} value{'' if len(point) == 1 else 's'}"
                     if isinstance(point, list) else "not a list")
            raise ExperimentFileError(
                f"{label} point {number} is {_toml(point)} ({count}); each point is a list "
                f"of {len(keys)} values, one per key: {', '.join(keys)}")
        for key, value in zip(keys, point, strict=True):
            _check(key, value, f"{label} {unit} {number}")
        points.append([stored(key, value) for key, value in zip(keys, point, strict=True)])
    grid[",".join(keys)] = points


def _check(key: str, value: Any, label: str) -> None:
    try:
        check_type(key, value if key != "variant" else str(value))
    except ExperimentFileError as error:
        raise ExperimentFileError(f"{label}: {error}") from None


def _zip_factor(tables: Any) -> tuple[str, list]:
    """The linked factor of the ``[[grid.zip]]`` tables: (its name, its points)."""
    if not isinstance(tables, list) or not tables or not all(
            isinstance(table, dict) for table in tables):
        raise ExperimentFileError(
            "[grid] zip must be an array of tables, one per linked point: [[grid.zip]] then "
            "\"cem.population\" = 30 and \"cem.reinserted\" = 22, and again for each point")
    rows = [_flat_table(table) for table in tables]
    keys = list(rows[0])
    if not keys:
        raise ExperimentFileError("[[grid.zip]] table 1 is empty; each table names the "
                                  "values of one point")
    for number, row in enumerate(rows, 1):
        if set(row) != set(keys):
            raise ExperimentFileError(
                f"[[grid.zip]] table {number} names {', '.join(row) or 'nothing'}, table 1 "
                f"names {', '.join(keys)}; every table must name the same keys")
    if len(keys) == 1:
        return keys[0], [row[keys[0]] for row in rows]
    return ",".join(keys), [[row[key] for key in keys] for row in rows]


def _flat_table(table: dict) -> dict[str, Any]:
    """A zip table's values by flat key (``cem.population = 30`` unquoted is a nested table)."""
    flat: dict[str, Any] = {}
    for key, value in table.items():
        if key in SECTIONS and isinstance(value, dict):
            flat.update({f"{key}.{name}": item for name, item in value.items()})
        else:
            flat[key] = value
    return flat


def swept(grid: Mapping[str, list]) -> dict[str, str]:
    """Every key the grid sweeps -> the name of its factor."""
    return {key: name for name in grid for key in factor_keys(name)}


def points(grid: Mapping[str, list]) -> Iterator[dict[str, Any]]:
    """The grid's points, one at a time: the product of its factors, in the file's order (one
    empty point if no grid). A linked factor gives all its keys at once."""
    names = list(grid)
    for choice in itertools.product(*(grid[name] for name in names)):
        point: dict[str, Any] = {}
        for name, value in zip(names, choice, strict=True):
            keys = factor_keys(name)
            point.update(zip(keys, value if len(keys) > 1 else [value], strict=True))
        yield point


def replaced(grid: Mapping[str, list], given: Mapping[str, str]) -> dict[str, list]:
    """The grid without the sweeps of the keys ``given`` a value (key -> how: ``--set
    cem.population``, ``--generations``): a value set on the command line replaces its sweep.
    A link is replaced whole, when all its keys are given; giving part of it is refused."""
    kept: dict[str, list] = {}
    for name, values in grid.items():
        keys = factor_keys(name)
        hit = [key for key in keys if key in given]
        if not hit:
            kept[name] = values
        elif len(hit) < len(keys):
            rest = [key for key in keys if key not in given]
            raise ExperimentFileError(
                f"{given[hit[0]]} cannot replace part of the linked [grid] values "
                f"{json.dumps(name)}; give "
                + " and ".join(f"--set {key}=VALUE" for key in rest)
                + " too, to replace the whole link, or change the link in the file")
    return kept


def with_derived(grid: Mapping[str, list], key: str, source: str, rule) -> dict[str, list]:
    """The grid with ``key`` linked to the factor sweeping ``source``, its value at each
    point ``rule(source's value)``: the derived value follows the swept one."""
    factor = swept(grid).get(source)
    if factor is None:
        return dict(grid)
    keys = factor_keys(factor)
    index = keys.index(source)
    points = [value if len(keys) > 1 else [value] for value in grid[factor]]
    linked = [[*point, rule(point[index])] for point in points]
    return {(",".join([*keys, key]) if name == factor else name):
            (linked if name == factor else values) for name, values in grid.items()}


def describe(point: Mapping[str, Any]) -> str:
    """``cem.population=30, variant=sarsa_td_lambda``: a grid point, as an error names it."""
    return ", ".join(f"{key}={value}" for key, value in point.items())


def _toml(value: Any) -> str:
    return json.dumps(value) if isinstance(value, (list, str, int, float)) else repr(value)
