"""Shared by coordinator and workers: the rover domain, the random streams, the wire protocol.

Nothing here imports sqlite, and only zenoh_sessions.py imports zenoh (ruff's banned-api rule in
pyproject.toml and tests/test_structure.py enforce it).
"""

from bfc.common import numba_cache

numba_cache.configure()
