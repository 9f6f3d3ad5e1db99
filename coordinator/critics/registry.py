"""The one registry of critic variants (method §4.4): an ordered ``name -> VariantSpec`` dict.

The order of :data:`VARIANTS` is the row order of the paper's Table 1, then the variants that are
not paper rows (``paper_row`` None), so every command that lists variants (``--variant all`` for
the paper's rows, ``--variant extended`` for every variant, ``bfc-results table``, the curves'
legend) follows it.
Adding a variant is one line here; the tests parametrise over this dict, so a new entry is
tested everywhere at once (tests/conftest.py).
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass

from bfc.common.errors import UnknownVariantError
from bfc.common.parameters import DEFAULT_PARAMETERS, Parameters
from bfc.coordinator.critics import ensemble, no_critic, plain
from bfc.coordinator.critics.base import FitnessCritic


@dataclass(frozen=True)
class VariantSpec:
    """What the rest of bfc needs to know of a variant, without building its tables."""

    name: str  #: CLI name (method §4.4), fixed: it is stored in every results database
    critic: type[FitnessCritic]  #: the class holding the run's 8 critics
    #: the kernel family that trains it: "plain" (one record table, method §4.1-4.2, 4.5),
    #: "single_ensemble", "combined_ensemble" (method §4.3) or "none"
    kernel: str
    paper_row: str | None  #: its row in the paper's Table 1; None if not a paper row
    #: the paper's converged score and its 95 % half-width
    paper_score: tuple[float, float] | None

    @property
    def has_critic(self) -> bool:
        """False for the baseline whose fitness is the episode's G itself."""
        return self.kernel != "none"

    @property
    def in_paper(self) -> bool:
        return self.paper_row is not None

    def create(self, parameters: Parameters = DEFAULT_PARAMETERS) -> FitnessCritic:
        """A fresh critic set for ``parameters``, every table at its initial value."""
        return self.critic(parameters)


def _spec(critic: type[FitnessCritic], kernel: str, row: str | None,
          score: tuple[float, float] | None) -> VariantSpec:
    return VariantSpec(critic.name, critic, kernel, row, score)


VARIANTS: dict[str, VariantSpec] = {spec.name: spec for spec in (
    _spec(ensemble.BidiEnsTdLambda, "combined_ensemble",
          "Bidirectional Ensemble TD(lambda)", (5.2, 0.23)),
    _spec(ensemble.BidiEnsTd0, "combined_ensemble", "Bidirectional Ensemble TD(0)", (0.7, 0.07)),
    _spec(ensemble.BidiEnsTd1, "combined_ensemble", "Bidirectional Ensemble TD(1)", (3.6, 0.22)),
    _spec(plain.BidirectionalTdLambda, "plain", "Bidirectional TD(lambda)", (1.3, 0.72)),
    _spec(ensemble.SarsaEnsTdLambda, "single_ensemble", "SARSA Ensemble TD(lambda)", (3.8, 0.12)),
    _spec(plain.SarsaTdLambda, "plain", "SARSA TD(lambda)", (3.6, 0.13)),
    _spec(ensemble.AdvEnsTdLambda, "combined_ensemble",
          "Advantage Ensemble TD(lambda)", (3.6, 0.29)),
    _spec(ensemble.StepwiseEns, "single_ensemble", "Step-Wise Ensemble", (3.6, 0.16)),
    _spec(plain.StepWise, "plain", "Step-Wise", (3.5, 0.15)),
    _spec(plain.TrajectoryWise, "plain", "Trajectory-Wise", (0.7, 0.16)),
    _spec(no_critic.NoCritic, "none", "No Fitness Critic", (0.9, 0.08)),
    # Not in the paper: after its eleven rows.
    _spec(plain.TrajectoryWiseKalman, "plain", None, None),
)}


def variant_names() -> list[str]:
    """Every variant's CLI name: Table 1 order, then the variants not in the paper."""
    return list(VARIANTS)


def paper_variant_names() -> list[str]:
    """The variants that are rows of the paper's Table 1, in its order."""
    return [name for name, spec in VARIANTS.items() if spec.in_paper]


def variant(name: str) -> VariantSpec:
    """The spec of ``name``; UnknownVariantError (with the nearest name) otherwise."""
    try:
        return VARIANTS[name]
    except KeyError:
        raise UnknownVariantError(unknown_variant_message(name)) from None


def unknown_variant_message(name: str) -> str:
    close = difflib.get_close_matches(name, VARIANTS, n=1)
    hint = f"did you mean {close[0]!r}? " if close else ""
    return f"unknown variant {name!r}; {hint}valid variants: {', '.join(VARIANTS)}"


def create_critic(name: str, parameters: Parameters = DEFAULT_PARAMETERS) -> FitnessCritic:
    """A fresh critic set (all tables at their initial values) for variant ``name``."""
    return variant(name).create(parameters)


def table_rank(name: str) -> tuple[int, str]:
    """Sort key: Table 1 order first, unknown names (from other versions) after, by name."""
    order = list(VARIANTS)
    return (order.index(name) if name in VARIANTS else len(order), name)
