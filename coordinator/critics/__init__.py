"""Fitness critics (method §4): the registry of variants and the functions over their tables.

Look a variant up in :data:`VARIANTS` (an ordered dict in Table 1 order) or with
:func:`variant`; ``critic_tables`` builds, trains, scores and names its tables. Importing this
package loads the registry alone, no numba kernel (the store reads it, and
``table_layouts``).

- ``registry``: one frozen :class:`VariantSpec` row per variant (kernel family, lambda
  schedule, the switches of its kernels);
- ``critic_tables``: a run's critics as functions over a dict of arrays, for every family;
- ``table_layouts``: the tables' layout per family (fresh, named, read back), without kernels;
- ``plain`` (functions), ``plain_kernels`` (numba kernels over the record table): the
  one-table critics of method §4.1, 4.2 and 4.5;
- ``ensemble`` (functions), ``ensemble_storage`` (the tables), ``ensemble_update_kernels``
  (one update of one ensemble) and ``ensemble_generation_kernels`` (a whole generation):
  method §4.3;
- ``no_critic``: the baseline without tables;
- ``returns`` and ``schedules``: the per-step targets and the lambda schedules (method §4.6).
"""

from bfc.coordinator.critics.registry import (
    VARIANTS,
    VariantSpec,
    paper_variant_names,
    table_rank,
    variant,
    variant_names,
)

__all__ = [
    "VARIANTS",
    "VariantSpec",
    "paper_variant_names",
    "table_rank",
    "variant",
    "variant_names",
]
