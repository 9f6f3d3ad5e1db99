"""Where numba caches compiled kernels: a folder keyed by the hash of bfc's own source.

numba's ``cache=True`` checks only the source file of the function it compiles, so an edit to
a helper in another module (say common/sensing.py, called from the rollout kernel) would load
a stale kernel. Keying the cache folder on every source file of the package makes a cache hit
imply the same code. This runs from ``common/__init__.py``, before any kernel is decorated; a
user's own NUMBA_CACHE_DIR wins.
"""

from __future__ import annotations

import functools
import hashlib
import os
from pathlib import Path

_PACKAGES = ("common", "coordinator", "workers")


def source_digest(root: Path) -> str:
    digest = hashlib.sha256()
    for package in _PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            digest.update(str(path.relative_to(root)).encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


@functools.cache
def kernel_version() -> str:
    """The digest of the rollout code (everything in common/: the domain, sensing, the random
    streams, the protocol). Two processes with the same digest roll out the same
    trajectories for the same batch; a worker whose digest differs is refused (protocol.py).
    """
    digest = hashlib.sha256()
    root = Path(__file__).resolve().parent
    for path in sorted(root.glob("*.py")):
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def configure() -> None:
    if "NUMBA_CACHE_DIR" in os.environ:
        return
    root = Path(__file__).resolve().parent.parent
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "bfc" / "numba"
    os.environ["NUMBA_CACHE_DIR"] = str(base / source_digest(root))
    try:
        import numba.core.config

        numba.core.config.CACHE_DIR = os.environ["NUMBA_CACHE_DIR"]
    except ImportError:  # numba not importable: nothing to configure
        pass
