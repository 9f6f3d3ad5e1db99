"""Where numba caches compiled kernels: a folder keyed by the hash of the kernels' own source.

numba's ``cache=True`` checks only the source file of the function it compiles, so an edit to
a helper in another module (say common/sensing.py, called from the rollout kernel) would load
a stale kernel. The cache folder is keyed instead on :func:`kernel_sources`: every module of
bfc that defines a numba kernel, and every bfc module those import, transitively (their
constants and helpers are frozen into the kernels), with the ``__init__.py`` of each package
on the way (they run at import). A cache hit therefore implies the same kernel code, while an
edit elsewhere (the results tools, the service, the app) keeps the compiled kernels
(tests/test_kernel_cache.py). This runs from ``common/__init__.py``, before any kernel is
decorated; a user's own NUMBA_CACHE_DIR wins.
"""

from __future__ import annotations

import functools
import hashlib
import os
import re
from pathlib import Path

#: The installed package of each folder (pyproject.toml's package-dir).
_PACKAGES = {"common": "bfc.common", "coordinator": "bfc.coordinator", "workers": "bfc.workers"}
#: A numba decorator or kernel factory, as this code base writes them.
_KERNEL = re.compile(r"\b(njit|jit|intrinsic|overload|overload_method|cfunc|vectorize)\s*\(|"
                     r"@(numba\.)?(njit|jit|intrinsic|cfunc|vectorize)\b")
_IMPORTS_NUMBA = re.compile(r"^\s*(import numba\b|from numba\b)", re.MULTILINE)


def _modules(root: Path) -> dict[str, Path]:
    """Module name (bfc.common.domain, bfc.coordinator.critics) -> source file."""
    modules = {}
    for folder, package in _PACKAGES.items():
        for path in sorted((root / folder).rglob("*.py")):
            parts = path.relative_to(root / folder).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            modules[".".join((package, *parts))] = path
    return modules


#: ``from bfc.x import a, b`` (names possibly in parentheses over lines) or ``import bfc.x``,
#: anywhere in a file (imports inside functions count too).
_IMPORT = re.compile(r"^[ \t]*(?:from[ \t]+(bfc(?:\.\w+)*)[ \t]+import[ \t]+(\([^)]*\)|[^\n]*)"
                     r"|import[ \t]+(bfc(?:\.\w+)*))", re.MULTILINE)


def _imported(text: str, modules: dict[str, Path]) -> set[str]:
    """The bfc modules that ``text`` imports (as modules or names from them), and the
    packages they are in."""
    found: set[str] = set()
    for base, names, module in _IMPORT.findall(text):
        candidates = [module] if module else [base] + [
            f"{base}.{name.split()[0]}" for name in re.sub(r"#[^\n]*", "", names)
            .strip("()").replace("\n", " ").split(",") if name.strip()]
        for candidate in candidates:
            parts = candidate.split(".")
            for end in range(2, len(parts) + 1):  # the module and the packages it is in
                if ".".join(parts[:end]) in modules:
                    found.add(".".join(parts[:end]))
    return found


def kernel_sources(root: Path) -> list[Path]:
    """The source files whose content a compiled kernel may depend on (module docstring)."""
    modules = _modules(root)
    texts = {name: path.read_text(encoding="utf-8") for name, path in modules.items()}
    pending = [name for name, text in texts.items()
               if "numba" in text and _IMPORTS_NUMBA.search(text) and _KERNEL.search(text)]
    closure: set[str] = set()
    while pending:
        name = pending.pop()
        if name in closure:
            continue
        closure.add(name)
        parts = name.split(".")
        pending += [".".join(parts[:end]) for end in range(2, len(parts))
                    if ".".join(parts[:end]) in modules]  # its packages' __init__.py
        pending += sorted(_imported(texts[name], modules) - closure)
    return sorted(modules[name] for name in closure)


def source_digest(root: Path) -> str:
    """The digest of :func:`kernel_sources`: paths and contents."""
    digest = hashlib.sha256()
    for path in kernel_sources(root):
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
