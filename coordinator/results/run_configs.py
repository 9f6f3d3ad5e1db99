"""The runs' configurations as the report page shows them (issue 22): per arm, only the settings
that differ from the defaults of docs/method.md §7, those that differ among the arms first,
and the full configuration below (report_html.py folds it).

A stored run config (coordinator/store/run_config.py) is JSON: the variant, the seed, the
sensing mode (its name; an integer code in older databases), the generations, the evaluation
episodes and the parameters by section. Here it is flattened to the keys ``--set`` and
``--where`` name (``sensing``, ``evaluation_episodes``, ``domain.coupling``), with the
parameters a config stored before they were part of it did not hold taken at their defaults
(common/arms.py parameters_of), the sensing mode by name, and the seed and the variant left
out (every other part of the page names them).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, fields
from typing import Any

from bfc.common.arms import DEFAULT_SECTIONS, PARAMETER_KEYS, parameters_of
from bfc.common.constants import DEFAULT_GENERATIONS, SENSING_MODES
from bfc.coordinator.run_records import RunConfig

#: the run-level settings of a stored config, in the order shown (docs/method.md §7.2)
RUN_LEVEL_KEYS = ("sensing", "generations", "evaluation_episodes")
#: every setting's default (docs/method.md §7): the run-level ones, then the parameters
DEFAULTS: dict[str, Any] = {
    "sensing": "published",
    "generations": DEFAULT_GENERATIONS,
    "evaluation_episodes": next(item.default for item in fields(RunConfig)
                                if item.name == "evaluation_episodes"),
    **{key: DEFAULT_SECTIONS[key.split(".")[0]][key.split(".")[1]] for key in PARAMETER_KEYS},
}
#: the parts of a stored config that are not shown as settings
LEFT_OUT = ("seed", "variant")
_SENSING_NAMES = {code: name for name, code in SENSING_MODES.items()}


def flat_config(config_json: str) -> dict[str, Any]:
    """A stored config as ``{key: value}`` in :func:`ordered` order; ValueError for text that
    is not a JSON object."""
    body = json.loads(config_json)
    if not isinstance(body, dict):
        raise ValueError("a stored config is not a JSON object")
    flat: dict[str, Any] = {}
    for key, value in body.items():
        if key in LEFT_OUT or key == "parameters":
            continue
        if key == "sensing" and isinstance(value, int) and value in _SENSING_NAMES:
            value = _SENSING_NAMES[value]
        _flatten(key, value, flat)
    try:
        parameters = parameters_of(config_json)
    except (TypeError, AttributeError) as error:
        raise ValueError(f"a stored config's parameters do not fit: {error}") from None
    for section, values in parameters.items():
        for name, value in values.items():
            flat[f"{section}.{name}"] = value
    stored = body.get("parameters")
    if isinstance(stored, dict):  # a section or field this code does not know: kept as is
        for section, values in stored.items():
            _flatten(str(section), values, flat, known=False)
    return {key: flat[key] for key in ordered(flat)}


def _flatten(prefix: str, value: Any, into: dict[str, Any], known: bool = True) -> None:
    if isinstance(value, dict) and value:
        for key, item in value.items():
            _flatten(f"{prefix}.{key}", item, into, known)
    elif known or prefix not in into:
        into[prefix] = value


def ordered(keys: Any) -> list[str]:
    """``keys`` in the order of docs/method.md §7: the run-level settings, the parameters,
    then any other key by name."""
    rank = {key: index for index, key in enumerate((*RUN_LEVEL_KEYS, *PARAMETER_KEYS))}
    return sorted(keys, key=lambda key: (rank.get(key, len(rank)), key))


def value_text(value: Any) -> str:
    """How a value is written on a ``key = value`` line: as an experiment file writes it
    (``"published"``, ``3``, ``0.001``)."""
    return json.dumps(value)


@dataclass
class ArmConfig:
    """One arm's settings, as its block of the page shows them."""

    key: str  #: the arm's label (grouping.py)
    values: dict[str, list[Any]]  #: every setting -> its distinct values among the arm's runs
    shown: list[str] = field(default_factory=list)  #: the keys of the short list, in order
    among_arms: list[str] = field(default_factory=list)  #: the shown keys that differ among arms

    def differs_from_default(self, key: str) -> bool:
        return key not in DEFAULTS or any(value != DEFAULTS[key] for value in self.values[key])

    def line(self, key: str) -> str:
        """``domain.coupling = 3``; ``= 5 or 100`` when the arm's runs differ there."""
        return f"{key} = {' or '.join(value_text(value) for value in self.values[key])}"

    def default_note(self, key: str) -> str:
        """``(default 2)``, ``(the default)``, or "" for a key with no default."""
        if key not in DEFAULTS:
            return ""
        if self.differs_from_default(key):
            return f"(default {value_text(DEFAULTS[key])})"
        return "(the default)"


def arm_configs(arms: list[tuple[str, list[str]]]) -> list[ArmConfig]:
    """Each arm's :class:`ArmConfig`, from (its label, its runs' stored configs). Its short
    list: the settings that differ among the arms (even where this arm has the default), then
    the others that differ from the defaults; a config that is not JSON counts as empty."""
    shown = []
    for key, configs in arms:
        values: dict[str, list[Any]] = {}
        for config in configs:
            try:
                flat = flat_config(config)
            except ValueError:
                continue
            for name, value in flat.items():
                if value not in values.setdefault(name, []):
                    values[name].append(value)
        shown.append(ArmConfig(key, {name: values[name] for name in ordered(values)}))
    every_key = ordered({name for arm in shown for name in arm.values})
    among = [name for name in every_key
             if len({json.dumps(arm.values.get(name), sort_keys=True) for arm in shown}) > 1]
    for arm in shown:
        arm.among_arms = [name for name in among if name in arm.values]
        arm.shown = arm.among_arms + [name for name in arm.values if name not in among
                                      and arm.differs_from_default(name)]
    return shown
