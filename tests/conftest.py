"""Fixtures shared by the tests. ``variant`` runs a test once per entry of the registry, so a
variant added to coordinator/critics/registry.py is tested everywhere that asks for it."""

from __future__ import annotations

import pytest

from bfc.coordinator.critics import VARIANTS, VariantSpec


@pytest.fixture(params=list(VARIANTS))
def variant(request: pytest.FixtureRequest) -> VariantSpec:
    """Each registered variant's spec, in Table 1 order."""
    return VARIANTS[request.param]
