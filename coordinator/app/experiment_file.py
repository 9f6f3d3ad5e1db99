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

    [grid]                         # the product of these factors, times the seeds
    "domain.coupling" = [1, 2, 3]
    "cem.population,cem.reinserted" = [[30, 22], [50, 37]]   # linked: one factor

A value comes from, lowest first: the defaults (docs/method.md §7), the file, ``--set key=value``,
and the options given on the command line; a value set on the command line replaces its sweep
(coordinator/app/experiment_grid.py has the grid's forms: lists, links, ``[[grid.zip]]``). A
value the method defines from another (``cem.reinserted``, 3 * cem.population // 4, §2.4) is
derived, at each grid point, unless it is given anywhere. :func:`resolve` checks every key, type
and value before anything runs; an error names the key, what was expected and the fix.
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import fields
from pathlib import Path
from typing import Any

from bfc.common.domain import SENSING_MODES, sensing_code
from bfc.common.errors import BfcError
from bfc.common.parameters import DERIVED, DerivedField, Parameters
from bfc.common.protocol import MAX_EPISODES_PER_BATCH, MAX_MEMBERS
from bfc.common.zenoh_sessions import MAX_RESULT_BYTES
from bfc.coordinator.app import combinations, decide_settings, experiment_grid, limits
from bfc.coordinator.app.experiment_keys import (  # re-exported: the file's keys
    DEFAULTS,
    EXPERIMENT,
    GRID_EXPERIMENT_KEYS,
    SECTIONS,
    SERVICE,
    ExperimentFileError,
    all_keys,
    check_type,
    defaults,
    stored,
    unknown,
)
from bfc.coordinator.critics.variant_lists import VariantListError, parse_variants
from bfc.coordinator.run_records import RunConfig

__all__ = ["EXPERIMENT", "GRID_EXPERIMENT_KEYS", "SERVICE", "SECTIONS", "ExperimentFileError",
           "Settings", "all_keys", "configs_of", "defaults", "grid_points", "parse_set",
           "printed", "read_file", "resolve", "resolved", "run_configs", "to_toml"]


class Settings(dict):
    """Every key's value, in the flat form (``"domain.coupling": 2``), and :attr:`derived`:
    the keys whose value the method's rule gave (key -> its rule, common/parameters.py
    ``DERIVED``), which ``--print-config`` marks."""

    def __init__(self, values: dict[str, Any],
                 derived: dict[str, DerivedField] | None = None) -> None:
        super().__init__(values)
        self.derived = dict(derived or {})


def read_file(path: Path) -> tuple[dict[str, Any], dict[str, list]]:
    """(flat settings, checked grid) of an experiment file."""
    try:
        body = tomllib.loads(path.read_text())
    except OSError as error:
        raise ExperimentFileError(f"cannot read {path}: {error.strerror}") from None
    except tomllib.TOMLDecodeError as error:
        raise ExperimentFileError(f"{path} is not valid TOML: {error}") from None
    where = f"in {path}"
    flat: dict[str, Any] = {}
    grid: dict[str, list] = {}
    for key, value in body.items():
        if key == "grid":
            grid = experiment_grid.normalized(value, str(path))
        elif key in ("service", "decide", *SECTIONS):
            if not isinstance(value, dict):
                raise ExperimentFileError(f"{key!r} in {path} must be a table ([{key}])")
            if key == "decide":  # the table's presence makes the experiment a study
                flat["decide.enabled"] = True
            for name, item in value.items():
                if f"{key}.{name}" not in DEFAULTS:
                    raise unknown(f"{key}.{name}", where)
                flat[f"{key}.{name}"] = item
        elif key in EXPERIMENT:
            flat[key] = value
        else:
            raise unknown(key, where)
    return flat, grid


def parse_set(assignment: str) -> tuple[str, Any]:
    """``cem.elites=10`` -> ("cem.elites", 10); the value is read as TOML, else as text."""
    key, equals, text = assignment.partition("=")
    key = key.strip()
    if not equals or not key:
        raise ExperimentFileError(f"--set {assignment!r}: expected KEY=VALUE, e.g. "
                                  "--set cem.elites=10")
    if key not in DEFAULTS:
        raise unknown(key, "in --set")
    try:
        value = tomllib.loads(f"value = {text.strip()}")["value"]
    except tomllib.TOMLDecodeError:
        value = text.strip()
    return key, value


def resolve(flat: dict[str, Any], grid: dict[str, list], refuse_too_many: bool = True
            ) -> tuple[Settings, dict[str, list]]:
    """Every key's value (defaults filled in, derived values derived) and the grid, checked;
    ExperimentFileError. A derived key (common/parameters.py ``DERIVED``) that is given
    nowhere, neither set nor swept, is computed from its source, and follows it at each grid
    point (it joins the source's factor). An experiment of more runs than
    ``service.max_runs`` is refused (limits.py) before any point is built; with
    ``refuse_too_many`` False (--print-config) it is returned, its grid points not checked one
    by one."""
    settings = defaults()
    for key, value in flat.items():
        check_type(key, value)
        settings[key] = value
    grid = experiment_grid.normalized(grid)
    given = set(flat) | set(experiment_grid.swept(grid))
    derived: dict[str, DerivedField] = {}
    for field in DERIVED:
        if field.key not in given:
            settings[field.key] = field.rule(settings[field.source_key])
            derived[field.key] = field
            grid = experiment_grid.with_derived(grid, field.key, field.source_key, field.rule)
    settings = Settings({key: stored(key, value) for key, value in settings.items()}, derived)
    study = decide_settings.problem(settings, set(flat))
    if study is not None:
        raise ExperimentFileError(study)
    sized = settings  # a study is sized by its most seeds, and starts with start_seeds
    if decide_settings.enabled(settings):
        sized = settings | {"runs": settings["decide.max_seeds"]}
        settings["runs"] = settings["decide.start_seeds"]
    for problem in (limits.max_runs_problem(sized), limits.seed_problem(sized, grid)):
        if problem is not None:
            raise ExperimentFileError(problem)
    too_many = limits.too_many_runs(limits.size(sized, grid), settings["service.max_runs"])
    if too_many is not None:
        if refuse_too_many:
            raise ExperimentFileError(too_many)
        return settings, grid
    one_seed = {"runs": min(settings["runs"], 1)}  # a point's runs differ by their seed only
    for point in experiment_grid.points(grid):
        try:  # every point must make valid runs
            at_point = settings | point | one_seed
            combinations.check(at_point, grid, derived)
            run_configs(at_point)
        except ExperimentFileError as error:
            if not grid:
                raise
            shown = {key: value for key, value in point.items() if key not in derived}
            raise ExperimentFileError(
                f"grid point {experiment_grid.describe(shown)}: {error}") from None
    return settings, grid


def grid_points(grid: dict[str, list]):
    """The grid's points, one at a time (coordinator/app/experiment_grid.py ``points``)."""
    return experiment_grid.points(grid)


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
             refuse_too_many: bool = True) -> tuple[Settings, dict[str, list]]:
    """The settings and grid of ``start``: the defaults, the file at ``path``, the ``--set``
    assignments and the ``explicit`` command-line options, in that order (see
    :func:`resolve` for ``refuse_too_many``). A key given on the command line replaces its
    sweep; a key of a linked sweep is refused unless every key of the link is given."""
    flat, grid = read_file(path) if path is not None else ({}, {})
    given: dict[str, str] = {}
    for assignment in assignments:
        key, value = parse_set(assignment)
        flat[key] = value
        given[key] = f"--set {key}"
    flat.update(explicit)
    given.update({key: "--" + key.removeprefix("service.").replace("_", "-")
                  for key in explicit})
    return resolve(flat, experiment_grid.replaced(grid, given), refuse_too_many)


def configs_of(settings: dict[str, Any], grid: dict[str, list]) -> list[RunConfig]:
    """Every run of the experiment, in grid order, each once."""
    configs = [config for point in experiment_grid.points(grid)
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
    for value in limits.column(grid, "variant") or [settings["variant"]]:
        if value is not None:
            _variant_names([value] if isinstance(value, str) else list(value))
    found = limits.size(settings, grid)
    return to_toml(settings, grid, limits.size_comment(found, settings["service.max_runs"]))


def to_toml(settings: dict[str, Any], grid: dict[str, list], comment: str | None = None
            ) -> str:
    """The resolved configuration as an experiment file (``start --print-config``), with an
    optional comment line under the first. A derived value (:attr:`Settings.derived`) is
    written out, and a comment says from what it was derived."""
    derived = getattr(settings, "derived", {})
    lines = ["# bfc experiment: the full resolved configuration (bfc-coordinator start "
             "--config FILE runs it)"] + ([comment] if comment else [])
    study = decide_settings.enabled(settings)
    for key in EXPERIMENT:
        lines.append("# runs: the study's [decide] table decides them" if study and
                     key == "runs" else _line(key, settings[key]))
    for section in (*SECTIONS, "service", *(["decide"] if study else [])):
        lines += ["", f"[{section}]"]
        prefix = f"{section}."
        lines += [_line(key[len(prefix):], value) + _derived_note([key], derived)
                  for key, value in settings.items() if key.startswith(prefix)
                  and key != "decide.enabled"]
    if grid:
        lines += ["", "[grid]"] + [
            _line(json.dumps(name), values) + _derived_note(limits.factor_keys(name), derived)
            for name, values in grid.items()]
    return "\n".join(lines) + "\n"


def _derived_note(keys: list[str], derived: dict[str, DerivedField]) -> str:
    """``  # derived: ...``: which of ``keys`` were derived, and by which rule."""
    notes = [f"{key} = {field.formula} (docs/method.md {field.method_section})"
             for key in keys if (field := derived.get(key)) is not None]
    return f"  # derived, as it is set nowhere: {'; '.join(notes)}" if notes else ""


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
