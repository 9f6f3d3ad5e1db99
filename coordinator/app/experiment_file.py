"""Experiment files: everything ``bfc-coordinator start`` takes, and every parameter of
docs/method.md §7, in one TOML file, with ``--set`` overrides and grids (README, "Your own
experiments").

    variant = ["bidi_ens_td_lambda", "sarsa_td_lambda"]
    runs = 5                       # seeds seed .. seed + runs - 1
    generations = 2000

    [domain]                       # method §1; [cem] method §2; [critic] method §4
    rovers = 4

    [service]                      # how it is served: db, workers, listen, ...
    db = "study.db"

    [grid]                         # the product of these lists, times the seeds
    "domain.coupling" = [1, 2, 3]

A value comes from, lowest first: the defaults (docs/method.md §7), the file, ``--set key=value``,
and the options given on the command line. :func:`resolve` checks every key, type and value before
anything runs; an error names the key, what was expected and the nearest valid key.
"""

from __future__ import annotations

import difflib
import itertools
import json
import tomllib
from collections.abc import Iterator
from dataclasses import fields
from pathlib import Path
from typing import Any

from bfc.common.constants import DEFAULT_GENERATIONS
from bfc.common.domain import SENSING_MODES, sensing_code
from bfc.common.errors import BfcError
from bfc.common.parameters import CemParameters, CriticParameters, DomainParameters, Parameters
from bfc.common.protocol import MAX_EPISODES_PER_BATCH, MAX_MEMBERS
from bfc.common.zenoh_sessions import MAX_RESULT_BYTES
from bfc.coordinator.app import limits
from bfc.coordinator.critics.variant_lists import VariantListError, parse_variants
from bfc.coordinator.run_records import RunConfig

#: the experiment's own keys (top level of the file) and their defaults
EXPERIMENT = {"variant": None, "runs": 1, "seed": 0, "generations": DEFAULT_GENERATIONS,
              "sensing": "published", "evaluation_episodes": 100}
#: the [service] table: start's launch options (None: chosen at start, e.g. per core)
SERVICE = {"db": "results.db", "listen": "tcp/127.0.0.1:7447", "workers": None,
           "worker_processes": 0, "zenoh_config": None, "deadline": 30.0,
           "checkpoint_seconds": 300.0, "procs": None, "apply_threads": None,
           "max_active_runs": None, "quiet": False, "again": False,
           "max_runs": limits.DEFAULT_MAX_RUNS}
SECTIONS = {"domain": DomainParameters, "cem": CemParameters, "critic": CriticParameters}
#: keys a [grid] may sweep besides the parameters
GRID_EXPERIMENT_KEYS = ("variant", "seed", "generations", "sensing", "evaluation_episodes")


class ExperimentFileError(BfcError):
    """A bad experiment file, ``--set`` or grid: one line naming the key."""


def all_keys() -> list[str]:
    return list(_DEFAULTS)


def _unknown(key: str, where: str) -> ExperimentFileError:
    candidates = all_keys() + [*SECTIONS, "service", "grid"]
    nearest = difflib.get_close_matches(key, candidates, n=1, cutoff=0.5)
    hint = f"; did you mean {nearest[0]!r}?" if nearest else ""
    return ExperimentFileError(f"unknown key {key!r} {where}{hint}")


def _flat_defaults() -> dict[str, Any]:
    flat: dict[str, Any] = dict(EXPERIMENT)
    flat.update({f"service.{name}": value for name, value in SERVICE.items()})
    for section, values in Parameters().to_dict().items():
        flat.update({f"{section}.{name}": value for name, value in values.items()})
    return flat


#: every key, in the file's order, with its default (built once; defaults() hands out copies)
_DEFAULTS = _flat_defaults()


def defaults() -> dict[str, Any]:
    """Every key with its default: the flat form (``"domain.coupling": 2``)."""
    return dict(_DEFAULTS)


def read_file(path: Path) -> tuple[dict[str, Any], dict[str, list]]:
    """(flat settings, grid) of an experiment file."""
    try:
        body = tomllib.loads(path.read_text())
    except OSError as error:
        raise ExperimentFileError(f"cannot read {path}: {error.strerror}") from None
    except tomllib.TOMLDecodeError as error:
        raise ExperimentFileError(f"{path} is not valid TOML: {error}") from None
    where = f"in {path}"
    flat: dict[str, Any] = {}
    grid: dict[str, list] = {}
    known = _DEFAULTS
    for key, value in body.items():
        if key == "grid":
            if not isinstance(value, dict):
                raise ExperimentFileError(f"[grid] in {path} must be a table of lists")
            grid.update(value)
        elif key in ("service", *SECTIONS):
            if not isinstance(value, dict):
                raise ExperimentFileError(f"{key!r} in {path} must be a table ([{key}])")
            for name, item in value.items():
                if f"{key}.{name}" not in known:
                    raise _unknown(f"{key}.{name}", where)
                flat[f"{key}.{name}"] = item
        elif key in EXPERIMENT:
            flat[key] = value
        else:
            raise _unknown(key, where)
    return flat, grid


def parse_set(assignment: str) -> tuple[str, Any]:
    """``cem.elites=10`` -> ("cem.elites", 10); the value is read as TOML, else as text."""
    key, equals, text = assignment.partition("=")
    key = key.strip()
    if not equals or not key:
        raise ExperimentFileError(f"--set {assignment!r}: expected KEY=VALUE, e.g. "
                                  "--set cem.elites=10")
    if key not in _DEFAULTS:
        raise _unknown(key, "in --set")
    try:
        value = tomllib.loads(f"value = {text.strip()}")["value"]
    except tomllib.TOMLDecodeError:
        value = text.strip()
    return key, value


def _check_type(key: str, value: Any) -> None:
    default = _DEFAULTS[key]
    if key == "variant":
        ok = isinstance(value, str) or (isinstance(value, list) and value
                                        and all(isinstance(v, str) for v in value))
        expected = "a variant name or a list of them"
    elif default is None or key in ("service.db", "service.listen"):
        ok = value is None or isinstance(value, (str, int)) and not isinstance(value, bool)
        expected = "a number or a text"
    elif isinstance(default, bool):
        ok, expected = isinstance(value, bool), "true or false"
    elif isinstance(default, int):
        ok, expected = isinstance(value, int) and not isinstance(value, bool), "an integer"
    elif isinstance(default, float):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        expected = "a number"
    else:
        ok, expected = isinstance(value, str), "a text"
    if not ok:
        raise ExperimentFileError(f"{key} must be {expected}, got {value!r}")


def resolve(flat: dict[str, Any], grid: dict[str, list], refuse_too_many: bool = True
            ) -> tuple[dict[str, Any], dict]:
    """Every key's value (defaults filled in) and the grid, checked; ExperimentFileError.
    An experiment of more runs than ``service.max_runs`` is refused (limits.py) before any
    point is built; with ``refuse_too_many`` False (--print-config) it is returned, its grid
    points not checked one by one."""
    settings = defaults()
    for key, value in flat.items():
        _check_type(key, value)
        settings[key] = value
    checked_grid: dict[str, list] = {}
    for key, values in grid.items():
        if key not in _DEFAULTS or key.startswith("service.") or key == "runs":
            if key in _DEFAULTS:
                raise ExperimentFileError(f"[grid] cannot sweep {key!r}; it sweeps the "
                                          "experiment's keys and the parameters")
            raise _unknown(key, "in [grid]")
        if not isinstance(values, list) or not values:
            raise ExperimentFileError(f"[grid] {key!r} must be a non-empty list, got {values!r}")
        for value in values:
            _check_type(key, value if key != "variant" else str(value))
        checked_grid[key] = values
    for key, default in _DEFAULTS.items():  # 10 and 10.0 are one value: store it as 10.0
        if isinstance(default, float) and isinstance(settings[key], int):
            settings[key] = float(settings[key])
    for key, values in checked_grid.items():
        if isinstance(_DEFAULTS[key], float):
            checked_grid[key] = [float(value) for value in values]
    for problem in (limits.max_runs_problem(settings),
                    limits.seed_problem(settings, checked_grid)):
        if problem is not None:
            raise ExperimentFileError(problem)
    too_many = limits.too_many_runs(limits.size(settings, checked_grid),
                                    settings["service.max_runs"])
    if too_many is not None:
        if refuse_too_many:
            raise ExperimentFileError(too_many)
        return settings, checked_grid
    one_seed = {"runs": min(settings["runs"], 1)}  # a point's runs differ by their seed only
    for point in grid_points(checked_grid):
        run_configs(settings | point | one_seed)  # every point must make valid runs
    return settings, checked_grid


def grid_points(grid: dict[str, list]) -> Iterator[dict[str, Any]]:
    """The product of the grid's lists, in the file's order (one empty point if no grid),
    one at a time."""
    keys = list(grid)
    return (dict(zip(keys, values, strict=True))
            for values in itertools.product(*(grid[key] for key in keys)))


def parameters_of(settings: dict[str, Any]) -> Parameters:
    body = {section: {item.name: settings[f"{section}.{item.name}"] for item in fields(kind)}
            for section, kind in SECTIONS.items()}
    try:
        parameters = Parameters.from_dict(body)
    except (TypeError, ValueError) as error:
        raise ExperimentFileError(str(error)) from None
    domain = parameters.domain
    if domain.cells < 2:
        raise ExperimentFileError(f"domain.grid_rows x domain.grid_cols must make at least 2 "
                                  f"cells, got {domain.grid_rows} x {domain.grid_cols}")
    return parameters


def run_configs(settings: dict[str, Any], check_variants: bool = False) -> list[RunConfig]:
    """The runs of one grid point: each variant times ``runs`` seeds (with
    ``check_variants``, its variant lists resolved to names: ``all``, ``a,b``)."""
    variants = settings["variant"]
    if variants is None:
        raise ExperimentFileError("no variant: give --variant, `variant = ...` in the "
                                  "experiment file, or a [grid] of variants")
    variants = [variants] if isinstance(variants, str) else list(variants)
    if check_variants:
        variants = _variant_names(variants)
    for name, low in (("runs", 1), ("seed", 0), ("generations", 1), ("evaluation_episodes", 0)):
        if settings[name] < low:
            raise ExperimentFileError(f"{name} must be at least {low}, got {settings[name]}")
    if settings["seed"] + settings["runs"] > limits.SEED_LIMIT:
        raise ExperimentFileError(limits.seed_problem(settings, {}))
    try:
        sensing = sensing_code(settings["sensing"])
    except BfcError:
        raise ExperimentFileError(f"sensing must be one of {', '.join(SENSING_MODES)}, got "
                                  f"{settings['sensing']!r}") from None
    parameters = parameters_of(settings)
    _check_message_sizes(parameters, settings["evaluation_episodes"])
    return [RunConfig(variant=name, seed=settings["seed"] + offset, sensing=sensing,
                      generations=settings["generations"],
                      evaluation_episodes=settings["evaluation_episodes"],
                      parameters=parameters)
            for name in variants for offset in range(settings["runs"])]


def resolved(path: Path | None, assignments: list[str], explicit: dict[str, Any],
             refuse_too_many: bool = True) -> tuple[dict[str, Any], dict[str, list]]:
    """The settings and grid of ``start``: the defaults, the file at ``path``, the ``--set``
    assignments and the ``explicit`` command-line options, in that order (see
    :func:`resolve` for ``refuse_too_many``)."""
    flat, grid = read_file(path) if path is not None else ({}, {})
    for assignment in assignments:
        key, value = parse_set(assignment)
        flat[key] = value
        grid.pop(key, None)  # a value set on the command line replaces its sweep
    flat.update(explicit)
    for key in explicit:
        grid.pop(key, None)
    return resolve(flat, grid, refuse_too_many)


def configs_of(settings: dict[str, Any], grid: dict[str, list]) -> list[RunConfig]:
    """Every run of the experiment, in grid order, each once."""
    configs = [config for point in grid_points(grid)
               for config in run_configs(settings | point, check_variants=True)]
    return list(dict.fromkeys(configs))


def _variant_names(values: list[str]) -> list[str]:
    """The variants a list names (critics/variant_lists.py), or ExperimentFileError."""
    try:
        return parse_variants(values)
    except VariantListError as error:
        raise ExperimentFileError(f"variant: {error}") from None


def _check_message_sizes(parameters: Parameters, evaluation_episodes: int) -> None:
    """The largest batch of such a run must fit the protocol and the result key's cap."""
    domain = parameters.domain
    episodes = max(parameters.cem.population, evaluation_episodes) + 1  # + the logging one
    if parameters.cem.population > MAX_MEMBERS or episodes > MAX_EPISODES_PER_BATCH:
        raise ExperimentFileError(
            f"cem.population and evaluation_episodes must be at most "
            f"{MAX_EPISODES_PER_BATCH - 1} (the episodes of one batch), got "
            f"{parameters.cem.population} and {evaluation_episodes}")
    result_bytes = episodes * domain.steps * (3 * domain.rovers + 1) + 4096
    if result_bytes > MAX_RESULT_BYTES:
        raise ExperimentFileError(
            f"a batch of {episodes} episodes of {domain.rovers} rovers for {domain.steps} "
            f"steps returns about {result_bytes / 2**20:.1f} MiB, over the "
            f"{MAX_RESULT_BYTES // 2**20} MiB a result may be; lower domain.steps, "
            "domain.rovers, cem.population or evaluation_episodes")


def printed(settings: dict[str, Any], grid: dict[str, list]) -> str:
    """``start --print-config``: the configuration, with how many runs it makes (counted, not
    made), once its variants' names are checked."""
    for value in grid.get("variant", [settings["variant"]]):
        if value is not None:
            _variant_names([value] if isinstance(value, str) else list(value))
    found = limits.size(settings, grid)
    return to_toml(settings, grid, limits.size_comment(found, settings["service.max_runs"]))


def to_toml(settings: dict[str, Any], grid: dict[str, list], comment: str | None = None
            ) -> str:
    """The resolved configuration as an experiment file (``start --print-config``), with an
    optional comment line under the first."""
    lines = ["# bfc experiment: the full resolved configuration (bfc-coordinator start "
             "--config FILE runs it)"] + ([comment] if comment else [])
    for key in EXPERIMENT:
        lines.append(_line(key, settings[key]))
    for section in (*SECTIONS, "service"):
        lines += ["", f"[{section}]"]
        prefix = f"{section}."
        lines += [_line(key[len(prefix):], value) for key, value in settings.items()
                  if key.startswith(prefix)]
    if grid:
        lines += ["", "[grid]"] + [_line(json.dumps(key), values) for key, values in grid.items()]
    return "\n".join(lines) + "\n"


def _line(key: str, value: Any) -> str:
    if value is None:
        return f"# {key} = (chosen at start)"
    return f"{key} = {_value(value)}"


def _value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, list):
        return "[" + ", ".join(_value(item) for item in value) + "]"
    if isinstance(value, str):
        return json.dumps(value)
    return str(value)
