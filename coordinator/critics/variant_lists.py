"""Lists of variants as people write them (``--variant all``, ``stepwise,no_critic``), turned
into the registry's names: shared by ``bfc-coordinator start`` and ``bfc-results curves``."""

from __future__ import annotations

from bfc.common.errors import BfcError
from bfc.coordinator.critics.registry import (
    paper_variant_names,
    unknown_variant_message,
    variant_names,
)


class VariantListError(BfcError, ValueError):
    """A variant list names an unknown variant, or none at all."""


def parse_variants(values: list[str]) -> list[str]:
    """``all`` (the paper's eleven Table 1 rows), ``extended`` (those and the variants not in the
    paper), names, or comma-separated names, in the given order, without repeats;
    VariantListError for an unknown name or an empty list."""
    valid = variant_names()
    sets = {"all": paper_variant_names(), "extended": valid}
    chosen: list[str] = []
    for value in values:
        for name in (part.strip() for part in value.split(",")):
            if not name:
                continue
            for item in sets.get(name, [name]):
                if item not in valid:
                    raise VariantListError(unknown_variant_message(item) + " (or all, extended)")
                if item not in chosen:
                    chosen.append(item)
    if not chosen:
        raise VariantListError("give at least one variant")
    return chosen
