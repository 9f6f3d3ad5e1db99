"""The shape of the installed packages: no import cycle, and the science stays pure.

The imports are read from the installed ``bfc`` packages' source with ``ast``: module-level
imports, ``if TYPE_CHECKING:`` ones included, for cycles; every import, wherever it stands,
for what a package may depend on. ``python -m tests.test_structure`` prints the import arrows
between packages, counted.
"""

from __future__ import annotations

import ast
import importlib.util
import pkgutil
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


PACKAGES = ("bfc.common", "bfc.coordinator", "bfc.workers")


def _modules() -> dict[str, Path]:
    """Every module of the installed packages (bfc is a namespace: walked from its parts)."""
    found = {}
    for package in PACKAGES:
        spec = importlib.util.find_spec(package)
        assert spec is not None and spec.origin is not None
        found[package] = Path(spec.origin)
        for info in pkgutil.walk_packages(spec.submodule_search_locations, package + "."):
            module = importlib.util.find_spec(info.name)
            assert module is not None and module.origin is not None
            found[info.name] = Path(module.origin)
    return found


def _resolve(module: str, node: ast.ImportFrom, is_package: bool) -> str:
    if node.level == 0:
        return node.module or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[: len(base) - node.level + 1]
    return ".".join(base + ([node.module] if node.module else []))


def _imports(module: str, path: Path, top_level_only: bool) -> set[str]:
    tree = ast.parse(path.read_text())
    is_package = path.name == "__init__.py"
    names: set[str] = set()

    def visit(nodes: list[ast.stmt], top: bool) -> None:
        for node in nodes:
            if isinstance(node, ast.Import):
                names.update(alias.name for alias in node.names)
            elif isinstance(node, ast.ImportFrom):
                target = _resolve(module, node, is_package)
                names.add(target)
                names.update(f"{target}.{alias.name}" for alias in node.names)
            elif isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
                visit(node.body, top)  # a circle through a type is still a circle
            elif isinstance(node, (ast.If, ast.Try, ast.With)):
                for field in ("body", "orelse", "finalbody", "handlers"):
                    for child in getattr(node, field, []):
                        visit(child.body if isinstance(child, ast.ExceptHandler) else [child],
                              top)
            elif not top_level_only and hasattr(node, "body"):
                visit(node.body, False)

    visit(tree.body, True)
    return names


def _graph(top_level_only: bool) -> dict[str, set[str]]:
    modules = _modules()
    return {
        name: {target for target in _imports(name, path, top_level_only) if target in modules}
        for name, path in modules.items()
    }


def test_the_installed_packages_have_no_import_cycle() -> None:
    graph = _graph(top_level_only=True)
    state: dict[str, int] = {}  # 1 on the stack, 2 done
    stack: list[str] = []

    def visit(name: str) -> None:
        state[name] = 1
        stack.append(name)
        for target in sorted(graph[name]):
            if target == name or name.startswith(target + "."):
                continue  # a package's own __init__, imported by its modules: not a cycle
            if state.get(target) == 1:
                cycle = stack[stack.index(target):] + [target]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if target not in state:
                visit(target)
        stack.pop()
        state[name] = 2

    for name in sorted(graph):
        if name not in state:
            visit(name)


def test_the_science_imports_no_service_zenoh_sqlite_or_threads() -> None:
    forbidden = ("zenoh", "sqlite3", "sqlite_utils", "threading", "concurrent",
                 "bfc.coordinator.service", "bfc.coordinator.store", "bfc.coordinator.results")
    science = ("bfc.coordinator.science", "bfc.coordinator.critics", "bfc.common.domain",
               "bfc.common.sensing", "bfc.common.rng", "bfc.common.portable_math")
    offending = []
    for name, path in _modules().items():
        if not name.startswith(science):
            continue
        for target in _imports(name, path, top_level_only=False):
            if target.startswith(forbidden):
                offending.append(f"{name} imports {target}")
    assert not offending, offending


def test_pyproject_installs_every_package_folder() -> None:
    settings = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(settings["packages"])
    folders = {
        "bfc." + ".".join(init.parent.relative_to(ROOT).parts)
        for top in settings["package-dir"].values()
        for init in (ROOT / top).rglob("__init__.py")
    }
    assert listed == folders


def test_the_walk_sees_every_source_file() -> None:
    on_disk = {path.resolve() for top in ("common", "coordinator", "workers")
               for path in (ROOT / top).rglob("*.py")}
    assert {path.resolve() for path in _modules().values()} == on_disk


#: The modules that may import Zenoh: one edge per process kind, and the session opener.
ZENOH_EDGES = ("bfc.common.zenoh_sessions", "bfc.coordinator.service.zenoh_edge",
               "bfc.coordinator.service.member_zenoh_edge", "bfc.workers.zenoh_edge")

#: The run engine: what computes a generation, and every module holding numba kernels. The store
#: serialises a run's state through the kernel-free layouts (critics.registry,
#: critics.table_layouts, critics.ensemble_storage, science.cem_state), never runs it.
RUN_ENGINE = (
    "bfc.coordinator.run", "bfc.coordinator.generation", "bfc.coordinator.warm_up",
    "bfc.coordinator.run_checkpoints",
    "bfc.coordinator.critics.critic_tables", "bfc.coordinator.critics.plain",
    "bfc.coordinator.critics.ensemble", "bfc.coordinator.critics.no_critic",
    "bfc.coordinator.critics.plain_kernels", "bfc.coordinator.critics.ensemble_update_kernels",
    "bfc.coordinator.critics.ensemble_generation_kernels", "bfc.coordinator.critics.returns",
    "bfc.coordinator.science.cem", "bfc.coordinator.science.dirichlet_fit",
    "bfc.coordinator.science.dirichlet_sampling", "bfc.coordinator.science.special",
    "bfc.common.domain",
)


def _offending(inside: tuple[str, ...], forbidden: tuple[str, ...],
               allowed: tuple[str, ...] = ()) -> list[str]:
    """Every import, wherever it stands, from a module ``inside`` of a name ``forbidden``."""
    found = []
    for name, path in _modules().items():
        if not name.startswith(inside) or name in allowed:
            continue
        for target in _imports(name, path, top_level_only=False):
            if any(target == f or target.startswith(f + ".") for f in forbidden):
                found.append(f"{name} imports {target}")
    return sorted(set(found))


def test_only_the_edges_import_zenoh() -> None:
    assert not _offending(PACKAGES, ("zenoh",), allowed=ZENOH_EDGES)


def _loaded_by(module: str, graph: dict[str, set[str]]) -> dict[str, str]:
    """Every bfc module that importing ``module`` loads, each with the module that imports it:
    every import followed, wherever it stands, and a module's packages (whose ``__init__`` runs
    first) counted as loaded by it."""
    found: dict[str, str] = {}
    waiting = [module]
    while waiting:
        name = waiting.pop()
        parts = name.split(".")
        parents = {".".join(parts[:size]) for size in range(1, len(parts))}
        for target in sorted((graph.get(name, set()) | parents) & graph.keys()):
            if target != module and target not in found:
                found[target] = name
                waiting.append(target)
    return found


def test_the_store_imports_no_run_engine_service_or_application() -> None:
    """Not directly nor through any module it loads: a store module importing a layout module
    that imports a kernel fails here."""
    forbidden = RUN_ENGINE + ("bfc.coordinator.service", "bfc.coordinator.app")
    graph = _graph(top_level_only=False)
    offending = []
    for name in sorted(graph):
        if not name.startswith("bfc.coordinator.store"):
            continue
        for target, importer in sorted(_loaded_by(name, graph).items()):
            if any(target == f or target.startswith(f + ".") for f in forbidden):
                offending.append(f"{name} loads {target} (imported by {importer})")
    assert not offending, offending


def test_workers_and_the_results_reader_import_no_command_line_code() -> None:
    assert not _offending(("bfc.workers",), ("bfc.coordinator",))
    assert not _offending(("bfc.coordinator.results",),
                          ("bfc.coordinator.app", "bfc.coordinator.service"))


def test_only_the_application_imports_the_application() -> None:
    assert not _offending(("bfc.common", "bfc.coordinator.service", "bfc.coordinator.store",
                           "bfc.coordinator.critics", "bfc.coordinator.science",
                           "bfc.coordinator.results", "bfc.workers"), ("bfc.coordinator.app",))


def layer_arrows() -> dict[tuple[str, str], int]:
    """Import arrows between packages (bfc.X.Y), counted, every import included."""
    def package(module: str) -> str:
        return ".".join(module.split(".")[:3])

    arrows: dict[tuple[str, str], int] = {}
    for name, targets in _graph(top_level_only=False).items():
        for target in targets:
            pair = (package(name), package(target))
            if pair[0] != pair[1]:
                arrows[pair] = arrows.get(pair, 0) + 1
    return arrows


if __name__ == "__main__":  # python -m tests.test_structure: the package graph, in words
    for (source, target), count in sorted(layer_arrows().items()):
        print(f"{source} -> {target} ({count})")
