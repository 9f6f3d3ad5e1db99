"""The fuzzer's messages: mutations of captured real ones, and which of them not to send.

They live in tests/support/mutations.py, which the tests use too (tests do not import bench);
this module is their name in the bench, for ``python -m bench.fuzz`` and ``--sizes``.
"""

from __future__ import annotations

from tests.support.mutations import (
    ACCEPTS,
    BIG_REPORT_BYTES,
    CAPS,
    NATURAL,
    Mutator,
    accepted_on,
    legitimate_sizes,
    roles,
)

__all__ = ["ACCEPTS", "BIG_REPORT_BYTES", "CAPS", "NATURAL", "Mutator", "accepted_on",
           "legitimate_sizes", "roles"]
