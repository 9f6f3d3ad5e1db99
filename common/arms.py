"""One way to name a run's arm, for every output that names a run (docs/method.md §5.1).

An *arm* is a group of runs with the same variant and the same settings; the seeds are its
repetitions. A run's *settings* are its sensing mode, its planned generations and its
experiment parameters (common/parameters.py, docs/method.md §7), flattened to keys such as
``domain.coupling``. A run stored before the parameters were part of its config (its JSON has
no ``"parameters"``) has the default parameters.

An arm's *label* is the variant followed by ``key=value`` for every setting that differs among
the runs shown (``bidi_ens_td_lambda coupling=3``), with the short field name when no other
setting has it, else the full key. Settings equal across the runs shown are left out, so the
runs of the paper's experiment are labelled by their variant alone.

Pure: no database, no I/O. The results commands (coordinator/results/grouping.py), the end of
a sweep (coordinator/app/progress.py) and the coordinator's status answer
(coordinator/service/status.py) all label runs through :func:`arm_labels`.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from bfc.common.parameters import DEFAULT_PARAMETERS

#: the sections and fields of the parameters, with their defaults
DEFAULT_SECTIONS: dict[str, dict[str, Any]] = DEFAULT_PARAMETERS.to_dict()
#: the experiment parameters as flat keys, in sorting (and labelling) order
PARAMETER_KEYS: tuple[str, ...] = tuple(
    f"{section}.{name}" for section, values in DEFAULT_SECTIONS.items() for name in values
)
#: the settings of a run that are not experiment parameters
RUN_KEYS: tuple[str, ...] = ("sensing", "generations")
#: every setting a run is grouped by, in sorting (and labelling) order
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


def default_of(key: str) -> Any:
    """The default value of a setting; for the sensing mode and the generations, a value of
    their type (``published``, 0), as reading a ``--where`` value needs."""
    if key == "sensing":
        return "published"
    if key == "generations":
        return 0
    section, name = key.split(".", 1)
    return DEFAULT_SECTIONS[section][name]


def parameters_of(config_json: str | None) -> dict[str, dict[str, Any]]:
    """The full parameters of a stored run config: the defaults, overridden by what it holds
    (nothing, for a config stored before the parameters were part of it)."""
    body = json.loads(config_json) if config_json else {}
    stored = (body.get("parameters") or {}) if isinstance(body, dict) else {}
    return {section: {**defaults, **(stored.get(section) or {})}
            for section, defaults in DEFAULT_SECTIONS.items()}


def settings_of(run: Mapping[str, Any], config_json: str | None) -> dict[str, Any]:
    """The flat settings of a run (a dict with ``sensing`` and ``generations_planned``, as a
    run summary has them) and its stored config."""
    settings: dict[str, Any] = {"sensing": run["sensing"],
                                "generations": run["generations_planned"]}
    for section, values in parameters_of(config_json).items():
        for name, value in values.items():
            settings[f"{section}.{name}"] = value
    return settings


def readable_settings_of(run: Mapping[str, Any], config_json: str | None) -> dict[str, Any]:
    """:func:`settings_of`, with the default parameters for a config that is not JSON (such a
    run fails with its reason when it is restored; its name should not fail first)."""
    try:
        return settings_of(run, config_json)
    except (TypeError, ValueError, AttributeError):
        return settings_of(run, None)


def differing_keys(settings: Sequence[Mapping[str, Any]], keys: Sequence[str] = SETTING_KEYS
                   ) -> list[str]:
    """The keys whose value is not the same in every one of ``settings``, in ``keys`` order."""
    return [key for key in keys if len({entry[key] for entry in settings}) > 1]


def format_value(value: Any) -> str:
    return str(value)


def make_label(variant: str, settings: Mapping[str, Any], shown: Sequence[str]) -> str:
    """``bidi_ens_td_lambda coupling=3``: the variant and the shown settings' values."""
    parts = [f"{short_name(key)}={format_value(settings[key])}" for key in shown]
    return " ".join([variant, *parts])


def arm_labels(runs: Iterable[Mapping[str, Any]], keys: Sequence[str] = SETTING_KEYS,
               unlabelled: Sequence[str] = ()) -> dict[int, str]:
    """run id -> its arm's label, for runs given as dicts with ``run_id``, ``variant`` and
    ``settings``: the variant and every one of ``keys`` that differs among ``runs``, but those
    ``unlabelled`` (shown in a column of their own, say)."""
    runs = list(runs)
    differing = differing_keys([run["settings"] for run in runs], keys)
    shown = [key for key in differing if key not in unlabelled]
    return {run["run_id"]: make_label(run["variant"], run["settings"], shown) for run in runs}


def run_name(label: str, seed: Any) -> str:
    """``bidi_ens_td_lambda coupling=3 seed 0``: how a line names one run of an arm."""
    return f"{label} seed {seed}"
