"""Fitness critics (method §4): the interface, the plain and ensemble tables, and the registry.

Look a variant up in :data:`VARIANTS` (an ordered dict in Table 1 order) or with
:func:`variant`; :func:`create_critic` builds its tables.

- ``base``: the :class:`FitnessCritic` interface and the bookkeeping every variant shares;
- ``plain`` (classes), ``plain_kernels`` (numba kernels and the record-table layout): the
  one-table critics of method §4.1, 4.2 and 4.5;
- ``ensemble`` (classes), ``ensemble_storage`` (the tables), ``ensemble_update_kernels``
  (one update of one ensemble) and ``ensemble_generation_kernels`` (a whole generation):
  method §4.3;
- ``returns`` and ``schedules``: the per-step targets and the lambda schedules (method §4.6).
"""

from bfc.coordinator.critics.base import FitnessCritic
from bfc.coordinator.critics.registry import (
    VARIANTS,
    VariantSpec,
    create_critic,
    paper_variant_names,
    table_rank,
    variant,
    variant_names,
)

__all__ = [
    "VARIANTS",
    "FitnessCritic",
    "VariantSpec",
    "create_critic",
    "paper_variant_names",
    "table_rank",
    "variant",
    "variant_names",
]
