"""The layout of a run's critic tables, per kernel family, without the kernels (method §4).

A run's critic tables are :data:`CriticTables`, a dict of numpy arrays in the layout its
variant's kernels work on. This module knows that layout and nothing of the training, so that
what stores, checks and restores the tables (store/checkpoint_checks.py) loads no numba code:

- :func:`fresh_tables`: the variant's tables at their initial values;
- :func:`named_tables`: copies of them as a checkpoint names them (names and bytes that do not
  change);
- :func:`tables_from_named`: fresh tables holding what :func:`named_tables` returned.

The plain family (critics/plain.py) keeps one array of records ``"records"`` float64[N, 4], the
fields :data:`VALUE`, :data:`VARIANCE`, :data:`LAST` and :data:`COUNT` of each key (the layout
critics/plain_kernels.py describes); its named tables are ``move_*``, ``target_*`` and, for
Bidirectional, ``u_*`` (value, variance, last_generation). The ensemble families
(critics/ensemble.py) keep ``"table.aggregate"`` and ``"table.subs"`` per ensemble
(critics/ensemble_storage.py), the Q ensembles interleaved with their combined ones; their
named tables are ``"table.field"``. The no-critic baseline has no tables.
"""

from __future__ import annotations

import numpy as np

from bfc.common.parameters import DomainParameters, Parameters
from bfc.coordinator.critics.ensemble_storage import EnsembleTables
from bfc.coordinator.critics.registry import (
    COMBINED_ENSEMBLE,
    NO_CRITIC,
    PLAIN,
    SINGLE_ENSEMBLE,
    VariantSpec,
)

#: A run's critic tables, in its variant's working layout (see the module docstring).
CriticTables = dict[str, np.ndarray]

# -- the plain family ----------------------------------------------------------------------------

#: Fields of a plain key's record (critics/plain_kernels.py).
VALUE = 0
VARIANCE = 1
LAST = 2
COUNT = 3
N_FIELDS = 4
#: The key of the one array of a plain critic's tables.
RECORDS = "records"
#: Named tables of :func:`named_plain_tables` -> record field.
_PLAIN_FIELDS = {"value": VALUE, "variance": VARIANCE, "last_generation": LAST}


def _u_offset(parameters: Parameters) -> int:
    domain = parameters.domain
    return domain.populations * domain.move_keys


def fresh_plain_tables(spec: VariantSpec, parameters: Parameters) -> CriticTables:
    """Records float64[N, 4] at their initial values (value 0, variance, last 0)."""
    domain = parameters.domain
    n_keys = _u_offset(parameters) + (domain.rovers * domain.observations if spec.with_u else 0)
    records = np.zeros((n_keys, N_FIELDS), np.float64)
    records[:, VARIANCE] = spec.initial_variance
    return {RECORDS: records}


def _named_plain_parts(spec: VariantSpec, parameters: Parameters,
                       records: np.ndarray) -> dict[str, np.ndarray]:
    """The [4, K] parts of the records named by :func:`named_plain_tables` (float64 views)."""
    domain = parameters.domain
    rovers, u_offset = domain.rovers, _u_offset(parameters)
    q_tables = records[:u_offset].reshape(domain.populations, domain.move_keys, N_FIELDS)
    u_tables = records[u_offset:].reshape(rovers, -1, N_FIELDS)
    parts = {}
    for field, code in _PLAIN_FIELDS.items():
        parts[f"move_{field}"] = q_tables[:rovers, :, code]
        parts[f"target_{field}"] = q_tables[rovers:, : domain.target_keys, code]
        if spec.with_u:
            parts[f"u_{field}"] = u_tables[:, :, code]
    return parts


def named_plain_tables(spec: VariantSpec, parameters: Parameters,
                       tables: CriticTables) -> dict[str, np.ndarray]:
    """Copies of every plain table as named arrays (critics/plain.py's names)."""
    return {
        name: np.array(part, np.int64 if name.endswith("_generation") else np.float64, order="C")
        for name, part in _named_plain_parts(spec, parameters, tables[RECORDS]).items()
    }


def plain_tables_from_named(spec: VariantSpec, parameters: Parameters,
                            named: dict[str, np.ndarray]) -> CriticTables:
    """Fresh plain tables holding what :func:`named_plain_tables` returned (copied in;
    ValueError if the names, shapes or dtypes do not fit the variant)."""
    tables = fresh_plain_tables(spec, parameters)
    parts = _named_plain_parts(spec, parameters, tables[RECORDS])
    if set(named) != set(parts):
        raise ValueError(f"{spec.name} state needs tables {sorted(parts)}, got {sorted(named)}")
    for name, part in parts.items():
        array = np.asarray(named[name])
        dtype = np.dtype(np.int64 if name.endswith("_generation") else np.float64)
        if array.shape != part.shape or array.dtype != dtype:
            raise ValueError(
                f"{spec.name} table {name} must be {dtype}{list(part.shape)}, "
                f"got {array.dtype}{list(array.shape)}"
            )
    for name, part in parts.items():
        part[...] = named[name]  # int64 generations < 2**53 are exact in float64
    return tables


# -- the ensemble families -----------------------------------------------------------------------

_SINGLE_TABLES = {"move": "move", "target": "target"}
_BIDIRECTIONAL_TABLES = {
    "move_q": "move",
    "target_q": "target",
    "u": "obs",
    "move_combined": "move",
    "target_combined": "target",
}
_ADVANTAGE_TABLES = {
    ("v" if name == "u" else name): keys for name, keys in _BIDIRECTIONAL_TABLES.items()
}


def table_keys(spec: VariantSpec) -> dict[str, str]:
    """An ensemble variant's table names -> kind of keys: "move" (obs, move), "target" (obs,
    target type) or "obs"; "move*" / "target*" tables are the policy critics'."""
    if spec.kernel == SINGLE_ENSEMBLE:
        return _SINGLE_TABLES
    return _ADVANTAGE_TABLES if spec.advantage else _BIDIRECTIONAL_TABLES


def key_count(domain: DomainParameters, kind: str) -> int:
    """How many keys a table of ``kind`` ("move", "target" or "obs") has."""
    return {"move": domain.move_keys, "target": domain.target_keys,
            "obs": domain.observations}[kind]


def tables_of(tables: CriticTables, name: str) -> EnsembleTables:
    """The ensemble ``name`` of a run's tables (views: writing them changes the tables)."""
    return EnsembleTables(tables[f"{name}.aggregate"], tables[f"{name}.subs"])


def fresh_ensemble_tables(spec: VariantSpec, parameters: Parameters) -> CriticTables:
    """Every ensemble of the variant at 0 (method §4), the combined ones interleaved with the
    Q ensembles they are fed from (the second update finds its cache lines loaded)."""
    domain = parameters.domain
    ensembles: dict[str, EnsembleTables] = {}
    if spec.kernel != SINGLE_ENSEMBLE:
        for policy in ("move", "target"):
            q, combined = EnsembleTables.zeros_interleaved(
                2, domain.rovers, key_count(domain, policy), domain.steps
            )
            ensembles[f"{policy}_q"], ensembles[f"{policy}_combined"] = q, combined
    tables: CriticTables = {}
    for name, kind in table_keys(spec).items():
        ensemble = ensembles.get(name) or EnsembleTables.zeros(
            domain.rovers, key_count(domain, kind), domain.steps)
        tables[f"{name}.aggregate"], tables[f"{name}.subs"] = ensemble.arrays()
    return tables


def named_ensemble_tables(spec: VariantSpec, parameters: Parameters,
                          tables: CriticTables) -> dict[str, np.ndarray]:
    """Copies of every ensemble as named arrays "table.field" (ensemble_storage.to_state)."""
    named: dict[str, np.ndarray] = {}
    for name in table_keys(spec):
        named.update(tables_of(tables, name).to_state(name))
    return named


def ensemble_tables_from_named(spec: VariantSpec, parameters: Parameters,
                               named: dict[str, np.ndarray]) -> CriticTables:
    """Fresh ensemble tables holding what :func:`named_ensemble_tables` returned (copied in;
    ValueError if the names, shapes or dtypes do not fit the variant)."""
    tables = fresh_ensemble_tables(spec, parameters)
    expected = set(named_ensemble_tables(spec, parameters, tables))
    if set(named) != expected:
        missing = sorted(expected - set(named))
        extra = sorted(set(named) - expected)
        raise ValueError(f"{spec.name} state: missing {missing}, unexpected {extra}")
    for name in table_keys(spec):
        tables_of(tables, name).load_state(name, named)
    return tables


# -- every family --------------------------------------------------------------------------------


def no_tables(spec: VariantSpec, parameters: Parameters, *_: object) -> CriticTables:
    """The no-critic baseline's tables: none."""
    return {}


def no_tables_from_named(spec: VariantSpec, parameters: Parameters,
                          named: dict[str, np.ndarray]) -> CriticTables:
    """The no-critic baseline's tables, from a state that must name none."""
    if named:
        raise ValueError("no_critic has no state to load")
    return {}


_FRESH = {PLAIN: fresh_plain_tables, SINGLE_ENSEMBLE: fresh_ensemble_tables,
          COMBINED_ENSEMBLE: fresh_ensemble_tables, NO_CRITIC: no_tables}
_NAMED = {PLAIN: named_plain_tables, SINGLE_ENSEMBLE: named_ensemble_tables,
          COMBINED_ENSEMBLE: named_ensemble_tables, NO_CRITIC: no_tables}
_FROM_NAMED = {PLAIN: plain_tables_from_named, SINGLE_ENSEMBLE: ensemble_tables_from_named,
               COMBINED_ENSEMBLE: ensemble_tables_from_named, NO_CRITIC: no_tables_from_named}


def fresh_tables(spec: VariantSpec, parameters: Parameters) -> CriticTables:
    """Fresh tables of the variant, every entry at its initial value."""
    return _FRESH[spec.kernel](spec, parameters)


def named_tables(spec: VariantSpec, parameters: Parameters,
                 tables: CriticTables) -> dict[str, np.ndarray]:
    """Copies of every table as the checkpoint names them: enough to resume exactly."""
    return _NAMED[spec.kernel](spec, parameters, tables)


def tables_from_named(spec: VariantSpec, parameters: Parameters,
                      named: dict[str, np.ndarray]) -> CriticTables:
    """New tables holding what :func:`named_tables` returned. ValueError, and nothing made,
    if the names, shapes or dtypes do not fit the variant."""
    return _FROM_NAMED[spec.kernel](spec, parameters, named)
