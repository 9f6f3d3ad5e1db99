"""The repository documents its own design: nothing in it cites a document outside it (a
design or a specification that lives elsewhere, or a shared folder beside the repository), and
every section of docs/design.md that the code, the help or the documents cite exists, as the
sections of docs/method.md they cite do.

docs/design.md's contents and anchors are checked by the same tests as docs/method.md's
(test_method_document.py, parametrized over both documents).
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

from tests.commands.test_method_document import anchors
from tests.commands.test_method_references import sections

ROOT = Path(__file__).resolve().parents[2]
DESIGN_DOCUMENT = ROOT / "docs" / "design.md"

#: What cites a document outside the repository: the outside design's and specification's
#: names (their sections, "<NAME> 7.1", or the files themselves), and the shared folder they
#: live in. Each is written so that this file's own source does not match it.
OUTSIDE = {
    "the outside design": re.compile(r"\bDESIGN\b"),
    "the outside specification": re.compile(r"\bSPEC\b"),
    "the shared folder beside the repository": re.compile(r"\.\./shared\b|/work/share[d]\b"),
}

#: "docs/design.md §4.2", "docs/design.md §1.5 and §6", "docs/method.md §7", "method §4.3"
_NUMBER = r"§(\d+(?:\.\d+)*)"
_MORE = r"((?:(?: and|,) §\d+(?:\.\d+)*)*)"
CITED = {
    "docs/design.md": re.compile(r"design\.md " + _NUMBER + _MORE),
    "docs/method.md": re.compile(r"method(?:\.md)? " + _NUMBER + _MORE),
}
#: a link to one of the design's sections from elsewhere: ``design.md#4-4-writer-claim``
DESIGN_LINK = re.compile(r"design\.md#([\w-]+)")


def tracked_files() -> dict[str, str]:
    """Every tracked text file (a file with a NUL byte in its first 8 KB is binary)."""
    names = subprocess.run(["git", "-C", str(ROOT), "ls-files", "-z"], capture_output=True,
                           check=True).stdout.decode().split("\0")
    texts = {}
    for name in filter(None, names):
        path = ROOT / name
        if not path.is_file():
            continue
        data = path.read_bytes()
        if b"\0" not in data[:8192]:
            texts[name] = data.decode(errors="replace")
    return texts


def cited_numbers(text: str, pattern: re.Pattern) -> list[str]:
    """Every section number ``pattern`` cites in ``text`` ("§1.5 and §6": 1.5 and 6)."""
    return [number for first, rest in pattern.findall(text)
            for number in [first, *re.findall(_NUMBER, rest)]]


def test_the_patterns_find_what_they_look_for() -> None:
    # So that the tests below can fail: each pattern finds a citation of its kind.
    assert OUTSIDE["the outside design"].search("the loop (" + "DESI" + "GN 7.1)")
    assert OUTSIDE["the outside specification"].search("see the " + "SPE" + "C of " + "May")
    assert OUTSIDE["the shared folder beside the repository"].search(
        "read " + ".." + "/shared/notes")
    assert not OUTSIDE["the outside specification"].search("SPECIALS = []")
    assert cited_numbers("(docs/design.md §1.5 and §6)", CITED["docs/design.md"]) == ["1.5", "6"]
    assert cited_numbers("[docs/method.md §7](docs/method.md)", CITED["docs/method.md"]) == ["7"]
    assert cited_numbers("method §4.3, §4.4", CITED["docs/method.md"]) == ["4.3", "4.4"]


def test_nothing_cites_a_document_outside_the_repository() -> None:
    citing = sorted(f"{name}: {what}" for name, text in tracked_files().items()
                    for what, pattern in OUTSIDE.items() if pattern.search(text))
    assert citing == []


def test_every_cited_section_exists() -> None:
    known = {document: sections(ROOT / document) for document in CITED}
    assert {"1.5", "2.4", "4.4", "6", "7.6"} <= known["docs/design.md"]
    missing = sorted({(name, document, number) for name, text in tracked_files().items()
                      for document, pattern in CITED.items()
                      for number in cited_numbers(text, pattern)
                      if number not in known[document]})
    assert missing == []


def test_the_code_cites_the_design() -> None:
    # The references that replaced the outside design's: the service, the store, the
    # protocol and the workers cite the sections that now hold what they implement.
    texts = tracked_files()
    for name, number in [("coordinator/service/span_checks.py", "7.4"),
                         ("coordinator/store/schema.py", "4.1"), ("common/protocol.py", "2"),
                         ("workers/cli.py", "5.2")]:
        assert number in cited_numbers(texts[name], CITED["docs/design.md"]), name
    assert "docs/design.md" in texts["README.md"]


def test_links_to_the_design_reach_its_anchors() -> None:
    defined = set(anchors(DESIGN_DOCUMENT.read_text()))
    broken = sorted({(name, anchor) for name, text in tracked_files().items()
                     for anchor in DESIGN_LINK.findall(text) if anchor not in defined})
    assert broken == []
