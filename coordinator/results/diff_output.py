"""How ``bfc-results diff`` prints its report (diff.py's dict) for a reader: the two runs,
what differs in their configs, the rows column by column, then the rebuild's stages side by
side, exact values at repr precision (diff_values.py)."""

from __future__ import annotations

import json
from typing import Any

from rich.console import Console
from rich.table import Table

from bfc.coordinator.results.diff_values import described


def _gap(value: float | None) -> str:
    if value is None:
        return "NULL in one run"
    return f"{value:.3g}"


def run_line(side: str, run: dict[str, Any]) -> str:
    return (f"run {side}: run {run['run_id']} of {run['database']}: {run['variant']} seed "
            f"{run['seed']}, {run['status']}, {run['generations']} of "
            f"{run['generations_planned']} generations (code {run['code_version']})")


def config_lines(report: dict[str, Any]) -> list[str]:
    """The configs' differences, the code versions and the environments, a line each."""
    differences = report["config_differences"]
    if differences:
        lines = ["configs differ: " + "; ".join(
            f"{item['key']} {json.dumps(item['a'])} | {json.dumps(item['b'])}"
            for item in differences)]
    else:
        lines = ["configs: the same (variant, seed and every setting)"]
    versions = report["code_versions"]
    code = (f"both {versions['a']}" if versions["a"] == versions["b"]
            else f"A {versions['a']} | B {versions['b']}")
    lines.append(f"code versions: {code} (this code: {versions['this_code']})")
    environment = report["environment_differences"]
    lines.append("environments: " + ("; ".join(
        f"{item['key']} {item['a']} | {item['b']}" for item in environment)
        if environment else "the same"))
    return lines


def rows_table(report: dict[str, Any]) -> Table:
    rows = report["rows"]
    table = Table(title=f"generations rows, {rows['compared']} compared bit for bit "
                        "(train_seconds left out)")
    for column, justify in (("column", "left"), ("rows differing", "right"),
                            ("first", "right"), ("largest |A - B|", "right"),
                            ("at generation", "right")):
        table.add_column(column, justify=justify)
    for column in rows["columns"]:
        if not column["differing"]:
            table.add_row(column["column"], "0", "-", "-", "-")
            continue
        table.add_row(column["column"], str(column["differing"]), str(column["first"]),
                      _gap(column["largest"]), str(column["largest_at"]))
    return table


def stages_table(rebuild: dict[str, Any]) -> Table:
    """One line per stage: equal, or the first part that differs with A's and B's values
    where the difference is largest."""
    where = ("the final evaluation" if rebuild["evaluation"]
             else f"generation {rebuild['generation']}")
    table = Table(title=f"{where}, stage by stage (A | B exactly, where |A - B| is largest)")
    for column, justify in (("stage", "left"), ("what", "left"), ("A", "right"),
                            ("B", "right"), ("largest difference", "right"),
                            ("where", "left")):
        table.add_column(column, justify=justify)
    for stage in rebuild["stages"]:
        if stage["equal"]:
            table.add_row(stage["stage"], "equal", "", "", "", "")
            continue
        for index, item in enumerate(stage["differences"]):
            count = (f" ({item['count']} of {item['size']} differ)" if item["size"] > 1
                     else "")
            table.add_row(stage["stage"] if index == 0 else "", item["what"], item["a"],
                          item["b"], "-" if item["largest"] is None else _gap(item["largest"]),
                          (item["where"] + count).strip())
    return table


def _found(first: dict[str, Any]) -> str:
    at = "the final evaluation" if first["evaluation"] else f"generation {first['generation']}"
    return f"{at}, {first['stage']}: {described(_difference(first))}"


def _difference(item: dict[str, Any]):
    from bfc.coordinator.results.diff_values import Difference

    return Difference(**{key: item[key] for key in (
        "stage", "what", "a", "b", "largest", "where", "count", "size")})


def print_report(report: dict[str, Any], console: Console) -> None:
    """The report as text on ``console``."""
    echo = console.print
    echo(run_line("A", report["run_a"]), highlight=False)
    echo(run_line("B", report["run_b"]), highlight=False)
    for line in config_lines(report) + report["notes"]:
        echo(line, highlight=False, markup=False)
    if report["equal"] and not report["rebuild"]:
        echo(f"equal: all {report['rows']['compared']} generations rows and the "
             "evaluation are the same, bit for bit", highlight=False)
        return
    rows = report["rows"]
    first = rows["first_differing_generation"]
    echo("rows: " + (f"first differ at generation {first}" if first is not None else
                     f"the {rows['compared']} both runs have are equal"), highlight=False)
    echo(rows_table(report))
    for item in report["first_rows"]:
        echo(f"  generation {first} {item['column']}: A {item['a']} | B {item['b']}",
             highlight=False, markup=False)
    evaluation = report["evaluation"]
    echo("evaluation: " + ("equal" if not evaluation else "; ".join(
        f"{item['column']} A {item['a']} | B {item['b']}" for item in evaluation)),
        highlight=False, markup=False)
    rebuild = report["rebuild"]
    if rebuild is None:
        echo("not rebuilt (--no-rebuild)", highlight=False)
        return
    if "skipped" in rebuild:
        echo(f"rebuild: {rebuild['skipped']}", highlight=False, markup=False)
        return
    for wrong in rebuild["stored_rows_not_computed"]:
        echo(wrong["message"], highlight=False, markup=False)
    if rebuild["stored_rows_not_computed"]:
        echo("so the stages of this code's rebuild would not explain the stored rows: "
             "none is named (rebuild with the code that made them)", highlight=False)
        return
    echo(f"rebuilt both runs from their configs ({rebuild['steps']} steps each); every "
         "rebuilt row is the stored one", highlight=False)
    echo(stages_table(rebuild))
    if rebuild["first_stage"] is None:
        echo("every stage of that generation is equal", highlight=False)
    else:
        echo("first difference there: " + _found(rebuild["first_stage"]), highlight=False,
             markup=False)
    earliest = rebuild["earliest"]
    if earliest is not None and (earliest["generation"], earliest["evaluation"]) != (
            rebuild["generation"], rebuild["evaluation"]):
        echo("first difference inside the runs (before it shows in a row): "
             + _found(earliest), highlight=False, markup=False)
