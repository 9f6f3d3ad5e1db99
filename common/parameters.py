"""The experiment's parameters as frozen dataclasses: the domain, the CEM and the critics.

Every field defaults to its value in docs/method.md §7 (so ``Parameters()`` is the paper's
experiment, and the constants of common/constants.py are these defaults).
The field names are the keys of an
experiment file: ``[domain] rovers = 4`` sets :attr:`DomainParameters.rovers`, and
``domain.coupling`` names :attr:`DomainParameters.coupling`. Each dataclass checks itself with
``validate()``, which raises ValueError naming the field, what was expected and what it got.
Sizes that follow from the fields (observation count, draws per step, survivors, ...) are
properties, never fields, so they cannot disagree with them.
A field the method defines from another (the reinserted count from the population, §2.4) is
a field with the default's value, listed in :data:`DERIVED`: an experiment file that does not
set it gets it computed from its own population (coordinator/app/experiment_file.py).

The sensing mode stays a field of the run's config (coordinator/run_records.py): the wire protocol
carries it per batch already, and it picks a code path, not a size.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields
from typing import Any

#: Per rover per step: the is_top coin, the is_left coin, the move and the target-type draw.
DRAWS_PER_ROVER_STEP = 4
#: Observation = target_type * 20 + quadrant * 5 + distance_bin (method §1.2).
QUADRANTS = 4
DISTANCE_BINS = 5
#: Moves LEFT, RIGHT, UP, DOWN, STAY (method §1.1).
MOVES = 5
#: Observations, moves and target types travel as uint8, rewards too (common/trajectories.py).
_UINT8_LIMIT = 256


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise ValueError(message)


def _check_int(prefix: str, name: str, value: object, low: int, high: int | None = None,
               high_name: str | None = None) -> None:
    label = f"{prefix}.{name}"
    _require(isinstance(value, int) and not isinstance(value, bool),
             f"{label} must be an integer, got {value!r}")
    assert isinstance(value, int)
    _require(value >= low, f"{label} must be at least {low}, got {value}")
    if high is not None:
        bound = f"{high_name} ({high})" if high_name else str(high)
        _require(value <= high, f"{label} must be at most {bound}, got {value}")


def _check_float(prefix: str, name: str, value: object, positive: bool) -> None:
    label = f"{prefix}.{name}"
    _require(isinstance(value, int | float) and not isinstance(value, bool),
             f"{label} must be a number, got {value!r}")
    assert isinstance(value, int | float)
    _require(math.isfinite(value), f"{label} must be finite, got {value}")
    if positive:
        _require(value > 0, f"{label} must be greater than 0, got {value}")
    else:
        _require(value >= 0, f"{label} must be at least 0, got {value}")


@dataclass(frozen=True)
class DomainParameters:
    """The tightly coupled multi-rover domain (method §1)."""

    grid_rows: int = 10  #: rows of the grid; rovers start on row grid_rows // 2
    grid_cols: int = 10  #: columns of the grid; rovers start on column grid_cols // 2
    rovers: int = 4  #: rovers of the team, each with a moving and a targeting policy
    pois: int = 4  #: POI slots (each respawns at a random cell when captured)
    coupling: int = 2  #: rovers needed on a POI's cell to capture it
    steps: int = 100  #: steps per episode

    def validate(self) -> DomainParameters:
        """Self, if every field is in range; else ValueError naming the field."""
        _check_int("domain", "grid_rows", self.grid_rows, 1)
        _check_int("domain", "grid_cols", self.grid_cols, 1)
        # Two rovers at least: the targeting policy needs another rover to look at. Each rover
        # adds a target type, and 20 observations per type must fit a uint8.
        _check_int("domain", "rovers", self.rovers, 2, _UINT8_LIMIT // (QUADRANTS * DISTANCE_BINS))
        _check_int("domain", "pois", self.pois, 1, _UINT8_LIMIT - 1)
        _check_int("domain", "coupling", self.coupling, 1, self.rovers, "domain.rovers")
        _check_int("domain", "steps", self.steps, 1)
        return self

    @property
    def cells(self) -> int:
        return self.grid_rows * self.grid_cols

    @property
    def start_row(self) -> int:
        return self.grid_rows // 2

    @property
    def start_col(self) -> int:
        return self.grid_cols // 2

    @property
    def target_types(self) -> int:
        """0 = the POI, k = the k-th ranked other rover (method §1.1): one per rover."""
        return self.rovers

    @property
    def others(self) -> int:
        """Entries of a rover's ranking of the other rovers."""
        return self.rovers - 1

    @property
    def observations(self) -> int:
        """target_types * 4 quadrants * 5 distance bins (method §1.2; 80 by default)."""
        return self.target_types * QUADRANTS * DISTANCE_BINS

    @property
    def move_keys(self) -> int:
        """(obs, move) keys of a moving critic (400 by default)."""
        return self.observations * MOVES

    @property
    def target_keys(self) -> int:
        """(obs, target type) keys of a targeting critic (320 by default)."""
        return self.observations * self.target_types

    @property
    def populations(self) -> int:
        """A moving and a targeting population per rover."""
        return 2 * self.rovers

    @property
    def draws_per_step(self) -> int:
        """Random draws of one step: 4 per rover, then a respawn draw per POI slot (20)."""
        return self.rovers * DRAWS_PER_ROVER_STEP + self.pois

    @property
    def max_distance(self) -> int:
        """The largest Manhattan distance on the grid."""
        return (self.grid_rows - 1) + (self.grid_cols - 1)


@dataclass(frozen=True)
class CemParameters:
    """The cross-entropy method over Dirichlet policies (method §2)."""

    population: int = 50  #: policies per population, and so teams (episodes) per generation
    elites: int = 25  #: best members whose policies the new distribution is fitted to
    kl_weight: float = 10.0  #: s, weight of KL(old || new) against the elites' cross-entropy
    #: worst members replaced by fresh samples: :func:`reinserted_for` of the population
    #: (3 * 50 // 4); an experiment file derives it from its population (:data:`DERIVED`)
    reinserted: int = 37
    initial_alpha: float = 1.0  #: every Dirichlet parameter at generation 0

    def validate(self) -> CemParameters:
        _check_int("cem", "population", self.population, 1)
        _check_int("cem", "elites", self.elites, 1, self.population,
                   "cem.population")
        _check_float("cem", "kl_weight", self.kl_weight, positive=False)
        _check_int("cem", "reinserted", self.reinserted, 0, self.population, "cem.population")
        _check_float("cem", "initial_alpha", self.initial_alpha, positive=True)
        return self

    @property
    def teams(self) -> int:
        """Training episodes per generation: team k takes the k-th member of each population."""
        return self.population

    @property
    def survivors(self) -> int:
        """Best members kept unchanged (13 by default)."""
        return self.population - self.reinserted


@dataclass(frozen=True)
class CriticParameters:
    """The fitness critics (method §4)."""

    #: q, variance added per generation to every table's keys (method §4.2, 4.3); the
    #: Trajectory-Wise variants add q / steps (method §4.5)
    process_noise: float = 0.001
    #: the combined ensemble's own q (method §4.3)
    combined_process_noise: float = 0.001
    #: variance of one measurement: per occurrence in the plain tables (method §4.2), of G in
    #: the Trajectory-Wise variants (4.5); an ensemble update's weight omega is its inverse (4.3)
    measurement_variance: float = 1.0
    #: c of the TD(lambda) schedule lambda_g = c / (c + g) (method §4.6)
    lambda_constant: float = 10000.0

    def validate(self) -> CriticParameters:
        _check_float("critic", "process_noise", self.process_noise, positive=False)
        _check_float("critic", "combined_process_noise", self.combined_process_noise,
                     positive=False)
        _check_float("critic", "measurement_variance", self.measurement_variance, positive=True)
        _check_float("critic", "lambda_constant", self.lambda_constant, positive=True)
        return self


def reinserted_for(population: int) -> int:
    """The members the method replaces by fresh draws (method §2.4): the worst three quarters,
    3 * population // 4 (37 of 50, 22 of 30)."""
    return 3 * population // 4


@dataclass(frozen=True)
class DerivedField:
    """A field the method defines from another field of its section (docs/method.md §7): an
    experiment that does not set it gets ``rule(source)``; one that sets it keeps its value."""

    section: str
    name: str  #: the derived field
    source: str  #: the field it is computed from
    rule: Callable[[int], int]
    formula: str  #: the rule in words, as the method writes it
    method_section: str  #: where docs/method.md defines it

    @property
    def key(self) -> str:
        return f"{self.section}.{self.name}"

    @property
    def source_key(self) -> str:
        return f"{self.section}.{self.source}"


#: The fields derived from another (the elites are not: the method fixes them at 25, §2.2).
DERIVED = (DerivedField("cem", "reinserted", "population", reinserted_for,
                        "3 * cem.population // 4", "§2.4"),)

_SECTIONS = {"domain": DomainParameters, "cem": CemParameters, "critic": CriticParameters}


@dataclass(frozen=True)
class Parameters:
    """Everything a run's science depends on besides its variant, sensing mode and seed."""

    domain: DomainParameters = field(default_factory=DomainParameters)
    cem: CemParameters = field(default_factory=CemParameters)
    critic: CriticParameters = field(default_factory=CriticParameters)

    def validate(self) -> Parameters:
        """Self, if every section is valid; else ValueError naming the first bad field."""
        for section in _SECTIONS:
            value = getattr(self, section)
            _require(isinstance(value, _SECTIONS[section]),
                     f"{section} must be {_SECTIONS[section].__name__}, got {value!r}")
            value.validate()
        return self

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """{"domain": {...}, "cem": {...}, "critic": {...}}, as an experiment file holds it."""
        return asdict(self)

    @classmethod
    def from_dict(cls, body: dict[str, Any]) -> Parameters:
        """The parameters of :meth:`to_dict`'s form; missing sections and fields keep their
        defaults. Raises ValueError on an unknown section or field (and on invalid values)."""
        _require(isinstance(body, dict), f"parameters must be a table, got {body!r}")
        unknown = sorted(set(body) - set(_SECTIONS))
        _require(not unknown, f"unknown parameter section(s) {unknown}; known: {list(_SECTIONS)}")
        sections = {}
        for name, kind in _SECTIONS.items():
            values = body.get(name, {})
            if isinstance(values, kind):
                sections[name] = values
                continue
            _require(isinstance(values, dict), f"{name} must be a table, got {values!r}")
            known = {item.name for item in fields(kind)}
            extra = sorted(set(values) - known)
            _require(not extra, f"unknown {name} parameter(s) {extra}; known: {sorted(known)}")
            sections[name] = kind(**values)
        return cls(**sections).validate()


#: docs/method.md's parameters, the defaults everywhere.
DEFAULT_DOMAIN = DomainParameters()
DEFAULT_CEM = CemParameters()
DEFAULT_CRITIC = CriticParameters()
DEFAULT_PARAMETERS = Parameters()
