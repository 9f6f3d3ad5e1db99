"""The keys of an experiment file (README "Your own experiments", docs/method.md §7): every key
with its default, the check of a value's type, and the one-line error of an unknown key naming
the nearest valid one. coordinator/app/experiment_file.py reads and resolves the file;
coordinator/app/experiment_grid.py reads its ``[grid]``.

The flat form names a key ``section.name`` (``"domain.coupling"``), as ``--set`` and ``[grid]``
do; the experiment's own keys (``variant``, ``runs``, ...) have no section.
"""

from __future__ import annotations

import difflib
from typing import Any

from bfc.common.constants import DEFAULT_GENERATIONS
from bfc.common.errors import BfcError
from bfc.common.parameters import CemParameters, CriticParameters, DomainParameters, Parameters
from bfc.coordinator.app import limits

#: the experiment's own keys (top level of the file) and their defaults
EXPERIMENT = {"variant": None, "runs": 1, "seed": 0, "generations": DEFAULT_GENERATIONS,
              "sensing": "published", "evaluation_episodes": 100}
#: the [service] table: start's launch options (None: chosen at start, e.g. per core)
SERVICE = {"db": "results.db", "listen": "tcp/127.0.0.1:7447", "workers": None,
           "worker_processes": 0, "zenoh_config": None, "deadline": 30.0,
           "checkpoint_seconds": 300.0, "procs": None, "apply_threads": None,
           "max_active_runs": None, "quiet": False, "again": False,
           "max_runs": limits.DEFAULT_MAX_RUNS}
#: the [decide] table: a study that decides its seeds (decide_settings.py)
DECIDE = {"enabled": False, "baseline": None, "alpha": 0.05, "min_effect": 0.0,
          "effect_size": 1.0, "start_seeds": 3, "add_seeds": 2, "max_seeds": 10}
SECTIONS = {"domain": DomainParameters, "cem": CemParameters, "critic": CriticParameters}
#: keys a [grid] may sweep besides the parameters
GRID_EXPERIMENT_KEYS = ("variant", "seed", "generations", "sensing", "evaluation_episodes")


class ExperimentFileError(BfcError):
    """A bad experiment file, ``--set`` or grid: one line naming the key."""


def _flat_defaults() -> dict[str, Any]:
    flat: dict[str, Any] = dict(EXPERIMENT)
    flat.update({f"service.{name}": value for name, value in SERVICE.items()})
    flat.update({f"decide.{name}": value for name, value in DECIDE.items()})
    for section, values in Parameters().to_dict().items():
        flat.update({f"{section}.{name}": value for name, value in values.items()})
    return flat


#: every key, in the file's order, with its default (built once; defaults() hands out copies)
DEFAULTS = _flat_defaults()


def defaults() -> dict[str, Any]:
    """Every key with its default: the flat form (``"domain.coupling": 2``)."""
    return dict(DEFAULTS)


def all_keys() -> list[str]:
    return list(DEFAULTS)


def sweepable(key: str) -> bool:
    """A key a [grid] may sweep: the experiment's keys but ``runs``, and the parameters."""
    return (key in DEFAULTS and not key.startswith(("service.", "decide."))
            and key != "runs")


def unknown(key: str, where: str) -> ExperimentFileError:
    """``unknown key 'cem.elite' in --set; did you mean 'cem.elites'?``"""
    candidates = all_keys() + [*SECTIONS, "service", "decide", "grid"]
    nearest = difflib.get_close_matches(key, candidates, n=1, cutoff=0.5)
    hint = f"; did you mean {nearest[0]!r}?" if nearest else ""
    return ExperimentFileError(f"unknown key {key!r} {where}{hint}")


def check_type(key: str, value: Any) -> None:
    """ExperimentFileError unless ``value`` has the type of ``key``'s default (an integer
    for a float is fine: 10 and 10.0 are one value)."""
    default = DEFAULTS[key]
    if key == "variant":
        ok = isinstance(value, str) or (isinstance(value, list) and value
                                        and all(isinstance(v, str) for v in value))
        expected = "a variant name or a list of them"
    elif key == "decide.baseline":
        ok, expected = value is None or isinstance(value, str), "a text"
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


def stored(key: str, value: Any) -> Any:
    """The value as a run stores it: an integer for a float key becomes that float."""
    if isinstance(DEFAULTS[key], float) and isinstance(value, int):
        return float(value)
    return value
