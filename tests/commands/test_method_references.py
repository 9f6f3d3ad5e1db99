"""The repository documents itself: code, help and docs cite its own method document
(docs/method.md, as "method §N"), never a specification outside the repository, and every
section they cite exists."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
#: the record of earlier measurements, which quotes the specification of its time
HISTORY = {"bench/HISTORY.md"}


def tracked_texts() -> dict[str, str]:
    names = subprocess.run(["git", "-C", str(ROOT), "ls-files"], capture_output=True,
                           text=True, check=True).stdout.split()
    return {name: (ROOT / name).read_text(errors="replace") for name in names
            if name.endswith((".py", ".md", ".toml", ".js", ".json5")) and (ROOT / name).exists()}


def sections() -> set[str]:
    text = (ROOT / "docs/method.md").read_text()
    return {match.replace("-", ".") for match in re.findall(r'<a id="(\d+(?:-\d+)*)-', text)}


def test_nothing_cites_a_specification_outside_the_repository() -> None:
    citing = sorted(name for name, text in tracked_texts().items()
                    if name not in HISTORY and re.search(r"\bSPEC\b", text))
    assert citing == []


def test_every_cited_section_of_the_method_exists() -> None:
    known = sections()
    assert {"1", "2.2", "4.4", "5", "7"} <= known
    cited = re.compile(r"method §(\d+(?:\.\d+)*)((?:(?: and|,) §\d+(?:\.\d+)*)*)")
    missing = sorted({(name, number) for name, text in tracked_texts().items()
                      for first, rest in cited.findall(text)
                      for number in [first, *re.findall(r"§(\d+(?:\.\d+)*)", rest)]
                      if number not in known})
    assert missing == []
