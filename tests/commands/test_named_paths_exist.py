"""Every file path that the code's docstrings and comments, the tests and the documents name
exists: a file moved or renamed leaves no stale pointer behind.

A path is a word ending in ``.py``, ``.md``, ``.js``, ``.toml`` or ``.sql``. With a folder in
it (``service/loop.py``) it must exist from the repository's root, from ``coordinator/``,
from the folder of the file that names it, or below one of the top-level folders; a bare
file name (``loop.py``) must be the name of some file of the repository. bench/HISTORY.md
is a record of the past and is not read.
"""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
TOPS = ("common", "coordinator", "workers", "tests", "bench", "deploy", "docs", ".ci")
PATH = re.compile(r"(?<![\w./-])((?:[\w.-]+/)*[\w-]+\.(?:py|md|js|toml|sql))(?![\w/])")
#: names that are not files of this repository (other projects', examples of a user's own)
NOT_OURS = {"conftest.py", "setup.py", "__main__.py", "my_study.toml", "study.toml",
            "experiment.toml", "seeds.toml", "huge.toml", "recovered.sql", "OUT.sql",
            "CHANGELOG.md"}


def _sources() -> list[Path]:
    found = [ROOT / "README.md", ROOT / "pyproject.toml"]
    for top in TOPS:
        for path in (ROOT / top).rglob("*"):
            if path.suffix in (".py", ".md", ".js") and ".venv" not in path.parts \
                    and path.name != "HISTORY.md" and "__pycache__" not in path.parts:
                found.append(path)
    return found


def _exists(name: str, basenames: set[str], folder: Path) -> bool:
    if name in NOT_OURS or name.startswith(("http", "../", "/")):
        return True
    if "/" not in name:
        return name in basenames
    if any((base / name).exists() for base in (ROOT, ROOT / "coordinator", folder)):
        return True
    return any((ROOT / top / name).exists() for top in TOPS)


def test_every_named_path_exists() -> None:
    basenames = {path.name for path in ROOT.rglob("*") if ".venv" not in path.parts}
    stale = []
    for source in _sources():
        for number, line in enumerate(source.read_text(errors="replace").splitlines(), 1):
            for name in PATH.findall(line):
                if not _exists(name.strip("."), basenames, source.parent):
                    stale.append(f"{source.relative_to(ROOT)}:{number}: {name}")
    assert not stale, "\n".join(stale)
