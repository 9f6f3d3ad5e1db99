"""Shared by coordinator and workers: the rover domain, the random streams, the wire protocol.

Nothing here imports zenoh or sqlite (enforced by ruff's banned-api rule in pyproject.toml).
"""

from bfc.common import numba_cache

numba_cache.configure()
