"""The repository documents itself: code, help and docs cite its own method document
(docs/method.md, as "method §N"), and every section they cite exists. That nothing cites a
document outside the repository is test_no_outside_references.py's to check."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def tracked_texts() -> dict[str, str]:
    names = subprocess.run(["git", "-C", str(ROOT), "ls-files"], capture_output=True,
                           text=True, check=True).stdout.split()
    return {name: (ROOT / name).read_text(errors="replace") for name in names
            if name.endswith((".py", ".md", ".toml", ".js", ".json5")) and (ROOT / name).exists()}


def sections(document: Path = ROOT / "docs/method.md") -> set[str]:
    """The numbers of a document's sections ("4.3"), from its anchors."""
    text = document.read_text()
    return {match.replace("-", ".") for match in re.findall(r'<a id="(\d+(?:-\d+)*)-', text)}


def test_every_cited_section_of_the_method_exists() -> None:
    known = sections()
    assert {"1", "2.2", "4.4", "5", "7"} <= known
    cited = re.compile(r"method §(\d+(?:\.\d+)*)((?:(?: and|,) §\d+(?:\.\d+)*)*)")
    missing = sorted({(name, number) for name, text in tracked_texts().items()
                      for first, rest in cited.findall(text)
                      for number in [first, *re.findall(r"§(\d+(?:\.\d+)*)", rest)]
                      if number not in known})
    assert missing == []
