"""The one registry of critic variants (method §4.4): an ordered ``name -> VariantSpec`` dict.

A variant is one frozen row: its kernel family, its lambda schedule and the switches of that
family's kernels. No variant is a class; the functions over a run's critic tables
(critics/critic_tables.py) read the row.

The order of :data:`VARIANTS` is the row order of the paper's Table 1, then the variants that are
not paper rows (``paper_row`` None), so every command that lists variants (``--variant all`` for
the paper's rows, ``--variant extended`` for every variant, ``bfc-results table``, the curves'
legend) follows it.
Adding a variant is one line here; the tests parametrise over this dict, so a new entry is
tested everywhere at once (tests/conftest.py).
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Callable
from dataclasses import dataclass

from bfc.common.errors import UnknownVariantError
from bfc.common.parameters import DEFAULT_PARAMETERS, Parameters
from bfc.coordinator.critics.schedules import lambda_td0, lambda_td1, lambda_td_lambda

#: A lambda schedule: (generation, lambda constant c) -> the trace factor (critics/schedules.py).
Schedule = Callable[[int, float], float]

PLAIN = "plain"
SINGLE_ENSEMBLE = "single_ensemble"
COMBINED_ENSEMBLE = "combined_ensemble"
NO_CRITIC = "none"

# The plain family's variant codes, as its kernels (critics/plain_kernels.py) take them: kept
# here, without the kernels, so that reading the registry compiles and loads no numba code.
STEPWISE = 0
SARSA = 1
BIDIRECTIONAL = 2
TRAJWISE_KALMAN = 3
TRAJWISE = 4


@dataclass(frozen=True)
class VariantSpec:
    """One variant: what the rest of bfc needs to know of it, and what its kernels are told."""

    name: str  #: CLI name (method §4.4), fixed: it is stored in every results database
    #: the kernel family that trains it: "plain" (one record table, method §4.1-4.2, 4.5),
    #: "single_ensemble", "combined_ensemble" (method §4.3) or "none"
    kernel: str
    paper_row: str | None  #: its row in the paper's Table 1; None if not a paper row
    #: the paper's converged score and its 95 % half-width
    paper_score: tuple[float, float] | None
    #: lambda schedule (method §4.6); None for the variants without traces (lambda is NaN)
    schedule: Schedule | None = None
    #: plain family: the kernel's variant code (critics/plain_kernels.py)
    plain_code: int = -1
    #: plain family: whether the critics have a U table (C = Q + U)
    with_u: bool = False
    #: plain family: the initial variance of every key
    initial_variance: float = math.inf
    #: plain family: q is per step (q / T per generation, the Trajectory-Wise variants, §4.5)
    noise_per_step: bool = False
    #: single-ensemble family: Step-Wise targets (G at every step) instead of SARSA's
    stepwise: bool = False
    #: combined-ensemble family: an obs-keyed V (Advantage, C = q - v) instead of U (Bidi)
    advantage: bool = False

    @property
    def has_critic(self) -> bool:
        """False for the baseline whose fitness is the episode's G itself."""
        return self.kernel != NO_CRITIC

    @property
    def in_paper(self) -> bool:
        return self.paper_row is not None

    def lambda_for(self, generation: int, parameters: Parameters = DEFAULT_PARAMETERS) -> float:
        """Trace factor used in ``generation``; NaN for variants without traces (method §4.6)."""
        if self.schedule is None:
            return math.nan
        return self.schedule(generation, parameters.critic.lambda_constant)


VARIANTS: dict[str, VariantSpec] = {spec.name: spec for spec in (
    VariantSpec("bidi_ens_td_lambda", COMBINED_ENSEMBLE, "Bidirectional Ensemble TD(lambda)",
                (5.2, 0.23), schedule=lambda_td_lambda),
    VariantSpec("bidi_ens_td0", COMBINED_ENSEMBLE, "Bidirectional Ensemble TD(0)", (0.7, 0.07),
                schedule=lambda_td0),
    VariantSpec("bidi_ens_td1", COMBINED_ENSEMBLE, "Bidirectional Ensemble TD(1)", (3.6, 0.22),
                schedule=lambda_td1),
    # U is trained with *reverse* targets as the paper describes; the code behind the
    # published 1.3 used forward targets by mistake (method §4.4).
    VariantSpec("bidi_td_lambda", PLAIN, "Bidirectional TD(lambda)", (1.3, 0.72),
                schedule=lambda_td_lambda, plain_code=BIDIRECTIONAL, with_u=True),
    VariantSpec("sarsa_ens_td_lambda", SINGLE_ENSEMBLE, "SARSA Ensemble TD(lambda)", (3.8, 0.12),
                schedule=lambda_td_lambda),
    VariantSpec("sarsa_td_lambda", PLAIN, "SARSA TD(lambda)", (3.6, 0.13),
                schedule=lambda_td_lambda, plain_code=SARSA),
    VariantSpec("adv_ens_td_lambda", COMBINED_ENSEMBLE, "Advantage Ensemble TD(lambda)",
                (3.6, 0.29), schedule=lambda_td_lambda, advantage=True),
    VariantSpec("stepwise_ens", SINGLE_ENSEMBLE, "Step-Wise Ensemble", (3.6, 0.16),
                stepwise=True),
    VariantSpec("stepwise", PLAIN, "Step-Wise", (3.5, 0.15), plain_code=STEPWISE),
    # Trajectory-Wise as the authors' published run did it (method §4.5): variances start at
    # +inf, and the original's chained variance rule stops it learning; q / 100 per generation.
    VariantSpec("trajwise", PLAIN, "Trajectory-Wise", (0.7, 0.16), plain_code=TRAJWISE,
                noise_per_step=True),
    VariantSpec("no_critic", NO_CRITIC, "No Fitness Critic", (0.9, 0.08)),
    # Not in the paper: after its eleven rows. Trajectory-Wise done right: one correct Kalman
    # step per trajectory for the measurement G, variances starting at 1 (method §4.5).
    VariantSpec("trajwise_kalman", PLAIN, None, None, plain_code=TRAJWISE_KALMAN,
                initial_variance=1.0, noise_per_step=True),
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


def table_rank(name: str) -> tuple[int, str]:
    """Sort key: Table 1 order first, unknown names (from other versions) after, by name."""
    order = list(VARIANTS)
    return (order.index(name) if name in VARIANTS else len(order), name)
