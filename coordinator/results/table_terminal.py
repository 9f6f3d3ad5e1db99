"""``bfc-results table`` in a terminal: the rows of table.py laid out for the terminal's width.

What a narrow terminal (80 columns) must never lose is a row's label: it is the only thing
that tells two groups apart (``bidi_ens_td_lambda population=30``). So the label column is
never cut (a label longer than its column wraps at its spaces, not inside a word), and the
table gives up room elsewhere first:
- a column whose value is the same in every row (sensing, generations) moves to the title;
- the paper's and overlap columns appear only when a row has the paper's configuration (else
  the title says that no row has it);
- below 120 columns the "paper row" column is left out (``--markdown`` and ``--json`` keep
  it), and the overlap cell is ``yes`` or ``no`` without our 1.96-SE interval (also in
  ``--json``, as ``converged_se196``);
- the table has no vertical rules, and its title is a line of its own above it, wrapped at
  the terminal's width.
The numbers are table.py's; this module only places them.
"""

from __future__ import annotations

from typing import Any

from rich import box
from rich.console import Console
from rich.table import Table

from bfc.coordinator.results.table import format_interval, paper_cells, split_rows

#: from this width on, the "paper row" column and the overlap's own interval are shown
WIDE = 120


def _constant(rows: list[dict[str, Any]], key: str) -> Any | None:
    """The value of ``key`` when every row has the same one, else None."""
    values = {row[key] for row in rows}
    return next(iter(values)) if len(values) == 1 else None


def _title(first: str, rows: list[dict[str, Any]], constants: dict[str, Any]) -> str:
    parts = [first]
    if constants.get("sensing") is not None:
        parts.append(f"{constants['sensing']} sensing")
    if constants.get("generations") is not None:
        parts.append(f"{constants['generations']} generations")
    common = rows[0]["common_parameters"] if rows else ""
    if common:
        parts.append(f"every run {common}")
    return ", ".join(parts)


def _overlap_cell(row: dict[str, Any], wide: bool) -> str:
    paper, overlap = paper_cells(row)
    return overlap if wide else overlap.split(" (", 1)[0]


def _view(title: str, columns: list[tuple[str, str]]) -> tuple[str, Table]:
    """(the title, printed above the table at the console's width, and the table)."""
    view = Table(box=box.SIMPLE_HEAD, pad_edge=False, show_edge=False)
    for name, justify in columns:
        view.add_column(name, justify=justify,  # type: ignore[arg-type]
                        no_wrap=name not in ("variant", "overlap"), overflow="fold")
    return title, view


def paper_table(rows: list[dict[str, Any]], where: str, width: int) -> tuple[str, Table]:
    """The paper's rows (Table 1 order) as a rich table for ``width`` columns."""
    wide = width >= WIDE
    constants = {key: _constant(rows, key) for key in ("sensing", "generations")}
    comparable = any(row["paper_configuration"] for row in rows)
    columns = [("variant", "left")]
    columns += [("paper row", "left")] if wide else []
    columns += [(key, "left" if key == "sensing" else "right")
                for key in ("sensing", "generations") if constants[key] is None]
    columns += [("runs", "right"), ("converged", "right"), ("evaluation", "right")]
    if comparable:
        columns += [("paper", "right"), ("overlap", "left")]
    note = ("paper's score and overlap ± 1.96 SE, the paper's interval" if comparable
            else "no row has the paper's configuration: 6000 generations, published "
                 "sensing, default parameters")
    title = _title(f"converged scores in {where}", rows, constants)
    title, view = _view(f"{title} (mean over distinct seeds ± 95 % t interval; {note})",
                        columns)
    for row in rows:
        cells = [row["label"]]
        cells += [row["paper_row"] or "-"] if wide else []
        cells += [str(row[key]) for key in ("sensing", "generations") if constants[key] is None]
        cells += [str(row["runs"]),
                  format_interval(row["converged_mean"], row["converged_ci95"]),
                  format_interval(row["evaluation_mean"], row["evaluation_ci95"])]
        if comparable:
            paper, _ = paper_cells(row)
            cells += [paper if row["paper_configuration"] else "-", _overlap_cell(row, wide)]
        view.add_row(*cells)
    return title, view


def extras_table(rows: list[dict[str, Any]], width: int) -> tuple[str, Table]:
    """The variants that are not paper rows, without the paper's columns."""
    constants = {key: _constant(rows, key) for key in ("sensing", "generations")}
    columns = [("variant", "left")]
    columns += [(key, "left" if key == "sensing" else "right")
                for key in ("sensing", "generations") if constants[key] is None]
    columns += [("runs", "right"), ("converged", "right"), ("evaluation", "right")]
    title, view = _view(_title("not in the paper", rows, constants) + " (± 95 % t interval)",
                        columns)
    for row in rows:
        cells = [row["label"]]
        cells += [str(row[key]) for key in ("sensing", "generations") if constants[key] is None]
        cells += [str(row["runs"]),
                  format_interval(row["converged_mean"], row["converged_ci95"]),
                  format_interval(row["evaluation_mean"], row["evaluation_ci95"])]
        view.add_row(*cells)
    return title, view


def print_table(rows: list[dict[str, Any]], where: str, console: Console) -> None:
    """Both tables, as wide as ``console`` is."""
    papers, extras = split_rows(rows)
    tables = ([paper_table(papers, where, console.width)] if papers else []) + (
        [extras_table(extras, console.width)] if extras else [])
    for index, (title, view) in enumerate(tables):
        if index:
            console.print()
        console.print(title, markup=False, highlight=False)
        console.print(view)
