"""How a rebuilt file is compared with the committed one, by what it shows.

- ``exact``: tables (Markdown, JSON), figure and replay data (JSON) and documents, byte for
  byte;
- ``figure``: a PNG by the JSON of the curves it draws, written beside it (NAME.json for
  NAME.png) by the same call; the pixels themselves depend on the matplotlib version;
- ``replay``: a GIF by the JSON of the replay it draws (the same NAME.json);
- ``page``: an HTML report by what it shows: the visible text of its tables, its replay data
  (``<script id=replay-data>``) and, once pages embed it, its ``<script id=page-data>``. The
  charts are SVG drawn from the same data, and the page's footer names the machine that made
  it, so neither is compared.

Each function returns a list of differences (empty: the same), one line each.
"""

from __future__ import annotations

import gzip
import html
import json
import re
from pathlib import Path

_TABLE = re.compile(r"<table\b[^>]*>(.*?)</table>", re.DOTALL)
_TAG = re.compile(r"<[^>]+>")
#: what a committed page must never name: a scratch or builder's path, a dirty build
LEAKS = ("/tmp", "/work", ".dirty")


def _script(text: str, script_id: str) -> str | None:
    match = re.search(rf"<script\b[^>]*\bid=\"?{script_id}\"?[^>]*>(.*?)</script>", text,
                      re.DOTALL)
    return None if match is None else match.group(1)


def table_text(page: str) -> list[str]:
    """Each table of the page as its visible text, one line per row, cells joined by " | "."""
    tables = []
    for table in _TABLE.findall(page):
        rows = re.split(r"</tr>", table)
        lines = []
        for row in rows:
            cells = [html.unescape(_TAG.sub("", cell)).strip()
                     for cell in re.split(r"</t[dh]>", row)]
            cells = [" ".join(cell.split()) for cell in cells if cell.strip()]
            if cells:
                lines.append(" | ".join(cells))
        tables.append("\n".join(lines))
    return tables


def page_data(page: str) -> dict:
    """What the page shows, to compare: the visible text of its tables, its replays and, if
    it embeds them, its page data."""
    replays = _script(page, "replay-data")
    shown = {"tables": table_text(page),
             "replays": None if replays is None else json.loads(replays)}
    embedded = _script(page, "page-data")
    if embedded is not None:
        shown["page-data"] = json.loads(embedded)
    return shown


def _first_difference(old, new, where: str = "") -> str:
    """Where two JSON-like values first differ."""
    if isinstance(old, dict) and isinstance(new, dict):
        for key in sorted(set(old) | set(new), key=str):
            if key not in old or key not in new:
                return f"{where}.{key}: only in the {'rebuilt' if key in new else 'committed'}"
            if old[key] != new[key]:
                return _first_difference(old[key], new[key], f"{where}.{key}")
    if isinstance(old, list) and isinstance(new, list):
        if len(old) != len(new):
            return f"{where}: {len(old)} items committed, {len(new)} rebuilt"
        for index, (a, b) in enumerate(zip(old, new, strict=True)):
            if a != b:
                return _first_difference(a, b, f"{where}[{index}]")
    text = f"{old!r} committed, {new!r} rebuilt"
    return f"{where}: {text if len(text) < 300 else text[:300] + '...'}"


def read_data(path: Path) -> bytes:
    """A file's bytes; a .gz file's content (gzip headers differ in nothing that matters)."""
    data = path.read_bytes()
    return gzip.decompress(data) if path.suffix == ".gz" else data


def write_data(path: Path, text: str) -> None:
    """``text`` to ``path``, gzip-compressed for a .gz path (no timestamp: same text, same
    bytes)."""
    data = text.encode()
    path.write_bytes(gzip.compress(data, mtime=0) if path.suffix == ".gz" else data)


def compare_exact(committed: Path, rebuilt: Path) -> list[str]:
    if not committed.exists():
        return [f"{committed}: not committed"]
    old, new = read_data(committed), read_data(rebuilt)
    if old == new:
        return []
    old_lines = old.decode(errors="replace").splitlines()
    new_lines = new.decode(errors="replace").splitlines()
    for number, (a, b) in enumerate(zip(old_lines, new_lines, strict=False), 1):
        if a != b:
            return [f"{committed}: line {number} differs:\n  committed: {a[:200]}\n"
                    f"  rebuilt:   {b[:200]}"]
    return [f"{committed}: {len(old_lines)} lines committed, {len(new_lines)} rebuilt"]


def data_path(image: Path) -> Path:
    """The JSON of what a figure or replay image draws, beside it: a replay's is the JSON that
    ``bfc-results replay`` writes; a figure's is gzip-compressed (every point of every curve,
    about 2 MB as text for Table 1)."""
    return image.with_suffix(".json") if image.suffix == ".gif" else image.with_suffix(
        ".json.gz")


def compare_drawn(committed: Path, rebuilt: Path) -> list[str]:
    """A figure or a replay image, by its data."""
    found = [] if committed.exists() else [f"{committed}: not committed"]
    return found + compare_exact(data_path(committed), data_path(rebuilt))


def compare_page(committed: Path, rebuilt: Path) -> list[str]:
    if not committed.exists():
        return [f"{committed}: not committed"]
    old, new = committed.read_text(), rebuilt.read_text()
    found = leaks(committed)
    old_data, new_data = page_data(old), page_data(new)
    if set(old_data) != set(new_data):
        found.append(f"{committed}: the committed page embeds {sorted(old_data)}, the rebuilt "
                     f"one {sorted(new_data)}")
    elif old_data != new_data:
        found.append(f"{committed}: {_first_difference(old_data, new_data)}")
    return found


def leaks(page: Path) -> list[str]:
    """The scratch paths and dirty builds a committed page names."""
    text = page.read_text()
    found = []
    for leak in LEAKS:
        index = text.find(leak)
        if index >= 0:
            found.append(f"{page}: names {leak!r}: ...{text[max(0, index - 60):index + 40]}...")
    return found


COMPARE = {"exact": compare_exact, "figure": compare_drawn, "replay": compare_drawn,
           "page": compare_page}
