"""Runs grouped and labelled by what differs: the variant, and every setting that is not the
same across the selected runs (``bfc-results table``, ``curves``, ``compare`` and the report).

A run's *settings* are its sensing mode, its planned generations and its experiment
parameters (common/parameters.py), flattened to keys such as ``domain.coupling``. A run stored
before the parameters were part of the config (its JSON has no ``"parameters"``) has the
default parameters. Runs are grouped by variant and settings; a group's label is the variant
followed by ``key=value`` for each setting that differs within the selection, with the short
field name (``coupling=3``) when no other setting has that name, else the full one. Settings
equal across every selected run are left out, so a database of the paper's experiment is
labelled by variant alone, as before. Groups sort by variant (Table 1 order), then by their
settings in :data:`SETTING_KEYS` order.

``--where KEY=VALUE`` selects runs by a setting; :func:`parse_where` reads it and names the
nearest valid key for a typo.
"""

from __future__ import annotations

import difflib
import json
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from bfc.common.parameters import DEFAULT_PARAMETERS
from bfc.coordinator.critics import table_rank
from bfc.coordinator.store.reads import ResultsReader

#: the sections and fields of the parameters, with their defaults
DEFAULT_SECTIONS: dict[str, dict[str, Any]] = DEFAULT_PARAMETERS.to_dict()
#: the settings a run is grouped by, in sorting (and labelling) order
PARAMETER_KEYS: tuple[str, ...] = tuple(
    f"{section}.{name}" for section, values in DEFAULT_SECTIONS.items() for name in values
)
RUN_KEYS: tuple[str, ...] = ("sensing", "generations")
SETTING_KEYS: tuple[str, ...] = (*RUN_KEYS, *PARAMETER_KEYS)


def short_name(key: str) -> str:
    """``coupling`` for ``domain.coupling`` when no other setting ends in that name."""
    name = key.rsplit(".", 1)[-1]
    clashes = [other for other in SETTING_KEYS if other.rsplit(".", 1)[-1] == name]
    return name if len(clashes) == 1 else key


#: short (unambiguous) and full names -> full key
KEY_NAMES: dict[str, str] = {
    **{key: key for key in SETTING_KEYS},
    **{short_name(key): key for key in SETTING_KEYS},
}


def parameters_of(config_json: str | None) -> dict[str, dict[str, Any]]:
    """The full parameters of a stored run config: the defaults, overridden by what it holds
    (nothing, for a config stored before the parameters were part of it)."""
    body = json.loads(config_json) if config_json else {}
    stored = (body.get("parameters") or {}) if isinstance(body, dict) else {}
    return {section: {**defaults, **(stored.get(section) or {})}
            for section, defaults in DEFAULT_SECTIONS.items()}


def settings_of(run: dict[str, Any], config_json: str | None) -> dict[str, Any]:
    """The flat settings of a run summary (variant, sensing, generations_planned) and its
    stored config."""
    settings: dict[str, Any] = {"sensing": run["sensing"],
                                "generations": run["generations_planned"]}
    for section, values in parameters_of(config_json).items():
        for name, value in values.items():
            settings[f"{section}.{name}"] = value
    return settings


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


def _default_of(key: str) -> Any:
    if key == "sensing":
        return "published"
    if key == "generations":
        return 0
    section, name = key.split(".", 1)
    return DEFAULT_SECTIONS[section][name]


def parse_where(items: Iterable[str] | None) -> dict[str, Any]:
    """``["domain.coupling=3", "sensing=corrected"]`` -> {full key: value of the setting's
    type}. ValueError for a malformed item, an unknown key (naming the nearest valid one) or a
    value of the wrong type."""
    where: dict[str, Any] = {}
    for item in items or []:
        key, equals, text = item.partition("=")
        key, text = key.strip(), text.strip()
        if not equals or not key or not text:
            raise ValueError(f"--where takes KEY=VALUE (e.g. domain.coupling=3), got {item!r}")
        if key not in KEY_NAMES:
            nearest = difflib.get_close_matches(key, list(KEY_NAMES), n=1, cutoff=0.5)
            hint = (f"did you mean {nearest[0]!r}?" if nearest
                    else f"valid keys: {', '.join(SETTING_KEYS)}")
            raise ValueError(f"unknown key {key!r} in --where {item!r}; {hint}")
        full = KEY_NAMES[key]
        kind = type(_default_of(full))
        try:
            value = kind(text)
        except ValueError:
            expected = {int: "an integer", float: "a number"}.get(kind, "a name")
            raise ValueError(f"--where {item!r}: {full} takes {expected}, got {text!r}"
                             ) from None
        where[full] = value
    return where


def matches(settings: dict[str, Any], where: dict[str, Any]) -> bool:
    return all(settings[key] == value for key, value in where.items())


def differing_keys(settings: Sequence[dict[str, Any]], keys: Sequence[str] = SETTING_KEYS
                   ) -> list[str]:
    """The keys whose value is not the same in every one of ``settings``, in ``keys`` order."""
    return [key for key in keys if len({entry[key] for entry in settings}) > 1]


def format_value(value: Any) -> str:
    return str(value)


def make_label(variant: str, settings: dict[str, Any], shown: Sequence[str]) -> str:
    """``bidi_ens_td_lambda coupling=3``: the variant and the shown settings' values."""
    parts = [f"{short_name(key)}={format_value(settings[key])}" for key in shown]
    return " ".join([variant, *parts])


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
