"""A study's decisions in ``bfc-results table`` and ``compare`` (docs/method.md §9).

For a database whose experiment decided its seeds (a ``[decide]`` table), the stored design
says the rule and the rounds; for any other finished study, ``--sequences`` applies a rule to
its runs as if it had been run as a study: the rounds are every seed count from 2 (a sequence
is valid at every count at once), or those of ``--rounds``. Either way the comparisons and
their states come from decisions.study_state, the function the scheduler decided with.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

from rich import box
from rich.console import Console
from rich.table import Table

from bfc.coordinator.results.decisions import Comparison, StudyDesign, study_state
from bfc.coordinator.results.grouping import selected_runs
from bfc.coordinator.results.sequences import (
    ABOVE,
    ASSUMPTIONS,
    BELOW,
    UNDECIDED,
    WITHIN,
    DecideRule,
)
from bfc.coordinator.store.reads import ResultsReader

#: the name of the interval, as the columns say it
INTERVAL = "anytime-valid 95 % interval"


def stored_design(db: ResultsReader) -> StudyDesign | None:
    """The design of the database's latest study, or None if it holds none."""
    designs = db.study_designs()
    if not designs:
        return None
    order = [row["id"] for row in db.experiments() if row["id"] in designs]
    latest = order[-1] if order else next(iter(designs))
    return StudyDesign.from_json(designs[latest])


def design_for(db: ResultsReader, runs: list[dict[str, Any]], baseline: str | None,
               rule: DecideRule | None, rounds: list[int] | None) -> StudyDesign:
    """The stored design, with what the options change; for a database without one, a
    design over every seed count from 2 (or ``rounds``) with the options' rule."""
    stored = stored_design(db)
    seeds = sorted({run["seed"] for run in runs}) or [0]
    first = stored.first_seed if stored is not None else seeds[0]
    most = max(2, sum(1 for seed in seeds if seed >= first))
    if rounds:
        start, add, top = rounds[0], 1, rounds[-1]
    elif stored is not None:
        start, add, top = stored.start_seeds, stored.add_seeds, stored.max_seeds
    else:
        start, add, top = 2, 1, most
    design = StudyDesign(rule or (stored.rule if stored is not None else DecideRule()),
                         start, add, top, first,
                         baseline if baseline is not None
                         else stored.baseline if stored is not None else None)
    return _with_rounds(design, rounds)


def _with_rounds(design: StudyDesign, rounds: list[int] | None) -> StudyDesign:
    return replace(design, given_rounds=tuple(rounds)) if rounds else design


def parse_rounds(text: str | None) -> list[int] | None:
    """``"3,5,7,9,10"`` -> [3, 5, 7, 9, 10]; ValueError unless increasing counts from 2."""
    if text is None:
        return None
    try:
        rounds = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise ValueError(f"--rounds takes seed counts such as 3,5,7,9,10, got {text!r}") from None
    if not rounds or rounds[0] < 2 or any(b <= a for a, b in zip(rounds, rounds[1:], strict=False)):
        raise ValueError(f"--rounds must be increasing seed counts from 2, got {text!r}")
    return rounds


def decision_rows(db: ResultsReader, design: StudyDesign,
                  where: dict[str, Any] | None = None) -> list[dict[str, Any]]:
    """One dict per comparison (decisions.Comparison.as_json), with the rounds."""
    runs = selected_runs(db, where)
    return [{**comparison.as_json(), "rounds": design.rounds}
            for comparison in study_state(runs, design)]


def study_comparisons(db: ResultsReader, design: StudyDesign,
                      where: dict[str, Any] | None = None) -> list[Comparison]:
    return study_state(selected_runs(db, where), design)


def _number(value: float | None, signed: bool = True) -> str:
    if value is None or not math.isfinite(value):
        return "-"
    return f"{value:+.2f}" if signed else f"{value:.2f}"


def interval_text(point: dict[str, Any] | None) -> str:
    """``[+0.21, +1.93]``, or ``unbounded`` (too few seeds to bound it yet)."""
    if point is None:
        return "-"
    if point["lower"] is None or point["upper"] is None:
        return "unbounded"
    return f"[{_number(point['lower'])}, {_number(point['upper'])}]"


def rounds_text(row: dict[str, Any]) -> str:
    """Each evaluated round's seeds and interval: ``3 unbounded; 5 [+0.21, +1.93]``."""
    return "; ".join(f"{point['pairs']} {interval_text(point)}" for point in row["points"])


def describe_design(design: StudyDesign, stored: bool) -> str:
    rule = design.rule
    where = "the study's [decide] design" if stored else "applied to these runs"
    return (f"decisions ({where}), each with its {INTERVAL}: alpha {rule.alpha:g} per "
            f"comparison, smallest effect "
            f"{rule.min_effect:g}, effect size {rule.effect_size:g}, seed rounds "
            f"{', '.join(map(str, design.rounds))} (docs/method.md §9)")


def decision_cell(row: dict[str, Any]) -> str:
    """``>``, ``<``, ``within`` or ``undecided``: the state, read from arm to baseline."""
    return {ABOVE: ">", BELOW: "<", WITHIN: "within", UNDECIDED: "undecided"}[row["state"]]


def print_decisions(rows: list[dict[str, Any]], design: StudyDesign, stored: bool,
                    console: Console) -> None:
    """The decisions as a terminal table that fits the console, then each comparison's
    rounds when the console is wide enough."""
    console.print(describe_design(design, stored), markup=False, highlight=False)
    table = Table(box=box.SIMPLE_HEAD, pad_edge=False, show_edge=False)
    for name, justify in (("arm", "left"), ("", "center"), ("baseline", "left"),
                          ("seeds", "right"), ("difference", "right"), ("interval", "right")):
        table.add_column(name, justify=justify, overflow="fold",  # type: ignore[arg-type]
                         no_wrap=name in ("arm", "baseline", "interval"))
    for row in rows:
        point = row["points"][-1] if row["points"] else None
        table.add_row(row["arm"], decision_cell(row), row["baseline"], str(row["seeds"]),
                      _number(point["mean"]) if point else "-", interval_text(point))
    console.print(table)
    print_rounds([(row["arm"], row["baseline"], row["points"]) for row in rows], console)


def print_rounds(rows: list[tuple[str, str, list[dict[str, Any]]]], console: Console) -> None:
    """Each comparison's rounds, its names on one line and its intervals indented below."""
    console.print(f"by round (seeds, {INTERVAL}):", markup=False, highlight=False)
    for arm, baseline, points in rows:
        console.print(f"  {arm} - {baseline}:", markup=False, highlight=False)
        console.print(f"    {rounds_text({'points': points})}", markup=False,
                      highlight=False)


def markdown_decisions(rows: list[dict[str, Any]], design: StudyDesign, stored: bool) -> str:
    lines = [describe_design(design, stored), "",
             f"| comparison | decision | seeds | difference | {INTERVAL} | by round |",
             "|---|---|---:|---:|---:|---|"]
    for row in rows:
        point = row["points"][-1] if row["points"] else None
        lines.append(f"| `{row['arm']}` - `{row['baseline']}` | {row['text']} | "
                     f"{row['seeds']} | {_number(point['mean']) if point else '-'} | "
                     f"{interval_text(point)} | {rounds_text(row)} |")
    return "\n".join(lines) + "\n\n" + ASSUMPTIONS + "\n"
