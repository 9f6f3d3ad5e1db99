"""How many examples a property test runs under the loaded Hypothesis profile (conftest.py):
the count a test names is its thorough count, scaled by the profile's max_examples / 100."""

from __future__ import annotations

from hypothesis import settings


def examples(thorough: int, **options) -> settings:
    """Settings for ``thorough`` examples under the "thorough" profile, a fifth (at least 3)
    under "quick"; ``options`` are passed on (stateful_step_count, suppress_health_check)."""
    scale = settings.default.max_examples / 100
    return settings(max_examples=max(3, round(thorough * scale)), deadline=None, **options)
