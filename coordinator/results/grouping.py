"""Runs grouped and labelled by what differs: the variant, and every setting that is not the
same across the selected runs (``bfc-results table``, ``curves``, ``compare``, ``runs`` and the
report).

A run's *settings* and an arm's *label* are common/arms.py's, the one naming of arms that the
coordinator's own lines share: the sensing mode, the planned generations and the experiment
parameters, flattened to keys such as ``domain.coupling``; a label is the variant followed by
``key=value`` for each setting that differs within the selection (``coupling=3``). Settings
equal across every selected run are left out, so a database of the paper's experiment is
labelled by variant alone, as before. Runs are grouped by variant and settings; groups sort by
variant (Table 1 order), then by their settings in :data:`SETTING_KEYS` order.

``--where KEY=VALUE`` selects runs by a setting; :func:`parse_where` reads it and names the
nearest valid key for a typo.
"""

from __future__ import annotations

import difflib
import json
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from bfc.common.arms import (
    DEFAULT_SECTIONS,
    KEY_NAMES,
    PARAMETER_KEYS,
    RUN_KEYS,
    SETTING_KEYS,
    arm_labels,
    differing_keys,
    format_value,
    make_label,
    parameters_of,
    readable_settings_of,
    settings_of,
    short_name,
)
from bfc.common.arms import default_of as _default_of
from bfc.coordinator.critics import table_rank
from bfc.coordinator.store.reads import ResultsReader

__all__ = [  # the naming of arms (common/arms.py), offered here with the grouping
    "DEFAULT_SECTIONS", "KEY_NAMES", "PARAMETER_KEYS", "RUN_KEYS", "SETTING_KEYS",
    "differing_keys", "format_value", "make_label", "parameters_of", "settings_of",
    "short_name", "RunGroup", "group_runs", "selected_runs", "parse_where", "matches",
    "with_settings", "nested_parameters", "has_default_parameters", "common_non_default",
    "run_listing",
]


def nested_parameters(settings: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The parameters part of flat settings, in :meth:`Parameters.to_dict` form."""
    nested: dict[str, dict[str, Any]] = {section: {} for section in DEFAULT_SECTIONS}
    for key in PARAMETER_KEYS:
        section, name = key.split(".", 1)
        nested[section][name] = settings[key]
    return nested


def has_default_parameters(settings: dict[str, Any]) -> bool:
    return all(settings[key] == DEFAULT_SECTIONS[key.split(".")[0]][key.split(".")[1]]
               for key in PARAMETER_KEYS)


def with_settings(summaries: list[dict[str, Any]], configs: dict[int, str | None]
                  ) -> list[dict[str, Any]]:
    """The run summaries, each with its ``settings`` (``configs``: run id -> config JSON)."""
    return [{**run, "settings": settings_of(run, configs.get(run["run_id"]))}
            for run in summaries]


def parse_where(items: Iterable[str] | None, option: str = "--where") -> dict[str, Any]:
    """``["domain.coupling=3", "sensing=corrected"]`` -> {full key: value of the setting's
    type}. ValueError for a malformed item, an unknown key (naming the nearest valid one) or a
    value of the wrong type; the message names ``option``."""
    where: dict[str, Any] = {}
    for item in items or []:
        key, equals, text = item.partition("=")
        key, text = key.strip(), text.strip()
        if not equals or not key or not text:
            raise ValueError(f"{option} takes KEY=VALUE (e.g. domain.coupling=3), got {item!r}")
        if key not in KEY_NAMES:
            nearest = difflib.get_close_matches(key, list(KEY_NAMES), n=1, cutoff=0.5)
            hint = (f"did you mean {nearest[0]!r}?" if nearest
                    else f"valid keys: {', '.join(SETTING_KEYS)}")
            raise ValueError(f"unknown key {key!r} in {option} {item!r}; {hint}")
        full = KEY_NAMES[key]
        kind = type(_default_of(full))
        try:
            value = kind(text)
        except ValueError:
            expected = {int: "an integer", float: "a number"}.get(kind, "a name")
            raise ValueError(f"{option} {item!r}: {full} takes {expected}, got {text!r}"
                             ) from None
        where[full] = value
    return where


def matches(settings: dict[str, Any], where: dict[str, Any]) -> bool:
    return all(settings[key] == value for key, value in where.items())


@dataclass
class RunGroup:
    """The runs of one variant with the same settings (of the keys grouped by)."""

    variant: str
    settings: dict[str, Any]
    label: str
    runs: list[dict[str, Any]] = field(default_factory=list)

    @property
    def parameters(self) -> dict[str, dict[str, Any]]:
        return nested_parameters(self.settings)


def group_runs(runs: list[dict[str, Any]], keys: Sequence[str] = SETTING_KEYS,
               differing: Sequence[str] | None = None, unlabelled: Sequence[str] = ()
               ) -> list[RunGroup]:
    """Runs (with ``settings``, see :func:`with_settings`) grouped by variant and ``keys``,
    in order. Labels show the ``differing`` keys (by default those that differ among ``runs``)
    that are grouped by and not ``unlabelled`` (shown in a column of their own, say)."""
    if differing is None:
        differing = differing_keys([run["settings"] for run in runs], keys)
    shown = [key for key in keys if key in differing and key not in unlabelled]
    groups: dict[tuple[str, tuple[Any, ...]], RunGroup] = {}
    for run in runs:
        values = tuple(run["settings"][key] for key in keys)
        identity = (run["variant"], values)
        if identity not in groups:
            settings = dict(run["settings"])
            groups[identity] = RunGroup(run["variant"], settings,
                                        make_label(run["variant"], settings, shown))
        groups[identity].runs.append(run)
    ordered = sorted(groups.items(), key=lambda item: (table_rank(item[0][0]), item[0]))
    return [group for _, group in ordered]


def selected_runs(db: ResultsReader, where: dict[str, Any] | None = None,
                  keep: Callable[[dict[str, Any]], bool] | None = None) -> list[dict[str, Any]]:
    """The database's run summaries, with their settings, that ``keep`` keeps (all by default)
    and that match ``where`` (see :func:`parse_where`)."""
    runs = with_settings(db.run_summaries(), db.run_configs())
    return [run for run in runs
            if (keep is None or keep(run)) and matches(run["settings"], where or {})]


def common_non_default(runs: list[dict[str, Any]]) -> str:
    """``coupling=3 steps=50``: the parameters every one of ``runs`` shares and that are not
    the defaults (not in any label, so a title says them); "" if none."""
    if not runs:
        return ""
    first = runs[0]["settings"]
    shared = [key for key in PARAMETER_KEYS
              if key not in differing_keys([run["settings"] for run in runs], [key])
              and first[key] != _default_of(key)]
    return " ".join(f"{short_name(key)}={format_value(first[key])}" for key in shared)


def _parsed(config_json: str | None) -> Any:
    """A stored config as JSON data (its text, if it is not JSON)."""
    try:
        return json.loads(config_json) if config_json is not None else None
    except ValueError:
        return config_json


def run_listing(db: ResultsReader, where: dict[str, Any] | None = None
                ) -> list[dict[str, Any]]:
    """The run summaries matching ``where`` (``bfc-results runs``), each with its
    ``settings``, its ``label`` (the variant and the parameters that differ among the runs
    listed: their sensing and generations have columns, as in ``table``), its ``arm`` (the
    variant and every setting that differs among the database's runs, as a replay's title
    names it: the same whatever ``where`` lists) and its stored ``config`` as JSON data. An
    unreadable config counts as the default parameters."""
    configs = db.run_configs()
    every = [{**run, "settings": readable_settings_of(run, configs.get(run["run_id"]))}
             for run in db.run_summaries()]
    arms = arm_labels(every)
    runs = [run for run in every if matches(run["settings"], where or {})]
    labels = arm_labels(runs, unlabelled=RUN_KEYS)
    return [{**run, "label": labels[run["run_id"]], "arm": arms[run["run_id"]],
             "config": _parsed(configs.get(run["run_id"]))} for run in runs]
