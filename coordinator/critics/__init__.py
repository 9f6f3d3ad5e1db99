"""Fitness critics behind a name registry (SPEC 4).

Importing this package registers every variant; look one up with :func:`create_critic`.
:func:`variant_names` lists them in the row order of the paper's Table 1.
"""

from coordinator.critics import (  # noqa: F401  (importing registers the variants)
    ensemble_variants,
    no_critic,
    plain,
)
from coordinator.critics.base import (
    FitnessCritic,
    create_critic,
    critic_class,
    register,
    variant_names,
)

__all__ = ["FitnessCritic", "create_critic", "critic_class", "register", "variant_names"]
