"""``bfc-results diff RUN_A RUN_B``: where two runs part, found from their rows and then their
stages.

Two runs, two run ids in one database or one in each of two (made, say, by two code versions):
1. their stored ``generations`` rows are compared bit for bit (every deterministic column,
   docs/method.md §3.3; ``train_seconds`` is timing), with their final evaluations
   (docs/method.md §5.3): the first generation whose rows differ, and per column the largest
   absolute difference and its generation;
2. their stored configs are compared setting by setting (variant, seed, every parameter of
   docs/method.md §7), with the code version and environment of each;
3. both runs are rebuilt from their configs to that generation (diff_rebuild.py: exact, since a
   run is a function of its config, docs/method.md §5.4), and the first stage that differs is
   named: the policies, the trajectories, a critic's tables or fitness, the CEM state, the
   logging episode or the row.

Everything here reads; the databases are opened read-only (store/reads/). Bad input (a run
that is not there, a run with no rows, a database that is not a bfc one) is a
:class:`DiffInputError`, one line.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from bfc.common.errors import BfcError
from bfc.coordinator.results.diff_values import (
    EVALUATION_COLUMNS,
    ROW_COLUMNS,
    absolute_difference,
    same_bits,
    value_text,
)
from bfc.coordinator.results.run_configs import flat_config
from bfc.coordinator.store.reads import ResultsReader


class DiffInputError(BfcError):
    """Runs that cannot be compared: the one line says why and what to do."""


@dataclass
class Side:
    """One of the two runs, as stored."""

    label: str  #: "A" or "B"
    run_id: int
    path: Path
    run: dict[str, Any]  #: its row of ``runs``
    rows: dict[int, dict[str, Any]]  #: generation -> its ``generations`` row
    evaluation: dict[str, Any] | None  #: its ``evaluations`` row
    provenance: dict[str, Any]  #: its experiment's code version, host, environment

    @property
    def name(self) -> str:
        return f"run {self.run_id}"

    def summary(self) -> dict[str, Any]:
        run = self.run
        return {"run_id": self.run_id, "database": str(self.path), "variant": run["variant"],
                "seed": run["seed"], "status": run["status"], "generations": len(self.rows),
                "generations_planned": run["generations"],
                "code_version": run.get("code_version")}


def load_side(reader: ResultsReader, run_id: int, label: str) -> Side:
    """Run ``run_id`` of ``reader``'s database; DiffInputError if it is not there or has no
    rows."""
    run = reader.run_row(run_id)
    if run is None:
        raise DiffInputError(f"there is no run {run_id} in {reader.path} "
                             f"(see `bfc-results runs --db {reader.path}`)")
    rows = {row["generation"]: row for row in reader.generation_rows(run_id)
            if isinstance(row["generation"], int)}
    if not rows:
        raise DiffInputError(f"run {run_id} in {reader.path} has no generations rows yet: "
                             "nothing to compare (resume it, or choose another run)")
    provenance = reader.experiment_provenance().get(run["experiment_id"], {})
    return Side(label, run_id, reader.path, run, rows, reader.evaluation_row(run_id),
                provenance)


# -- rows ----------------------------------------------------------------------------------------


@dataclass
class ColumnComparison:
    """One column over the generations both runs have."""

    column: str
    differing: int  #: generations where the two differ
    first: int | None  #: the first of them
    largest: float | None  #: the largest |A - B| (inf where one is NULL)
    largest_at: int | None  #: its generation (the first, on a tie)


@dataclass
class RowComparison:
    compared: int  #: generations both runs have
    only_a: list[int]
    only_b: list[int]
    columns: list[ColumnComparison]

    @property
    def first(self) -> int | None:
        """The first generation whose rows differ, of those both runs have."""
        firsts = [column.first for column in self.columns if column.first is not None]
        return min(firsts) if firsts else None


def compare_rows(a: dict[int, dict], b: dict[int, dict]) -> RowComparison:
    """Every deterministic column of the generations both have, bit for bit."""
    common = sorted(set(a) & set(b))
    columns = []
    for column in ROW_COLUMNS:
        differing, first, largest, largest_at = 0, None, None, None
        for generation in common:
            x, y = a[generation].get(column), b[generation].get(column)
            if same_bits(x, y):
                continue
            differing += 1
            first = generation if first is None else first
            gap = absolute_difference(x, y)
            if largest is None or gap > largest:
                largest, largest_at = gap, generation
        columns.append(ColumnComparison(column, differing, first, largest, largest_at))
    return RowComparison(len(common), sorted(set(a) - set(b)), sorted(set(b) - set(a)),
                         columns)


def compare_evaluations(a: dict | None, b: dict | None) -> list[dict[str, Any]]:
    """The evaluation fields that differ: column, A, B (text); a missing evaluation is
    ``none``."""
    if a is None and b is None:
        return []
    if a is None or b is None:
        return [{"column": "evaluation", "a": "present" if a else "none",
                 "b": "present" if b else "none"}]
    return [{"column": column, "a": value_text(a[column]), "b": value_text(b[column])}
            for column in EVALUATION_COLUMNS if not same_bits(a[column], b[column])]


# -- configurations ------------------------------------------------------------------------------


def settings(side: Side) -> dict[str, Any]:
    """The run's variant, seed and every setting of its stored config (docs/method.md §7)."""
    found: dict[str, Any] = {"variant": side.run["variant"], "seed": side.run["seed"]}
    try:
        found.update(flat_config(side.run["config"] or "{}"))
    except (ValueError, TypeError):
        found["config"] = side.run["config"]
    return found


def config_differences(a: Side, b: Side) -> list[dict[str, Any]]:
    """Each setting whose value differs: key, A's value, B's (None where one has none)."""
    ours, theirs = settings(a), settings(b)
    keys = list(ours) + [key for key in theirs if key not in ours]
    return [{"key": key, "a": ours.get(key), "b": theirs.get(key)}
            for key in keys if json.dumps(ours.get(key)) != json.dumps(theirs.get(key))]


def environment_differences(a: Side, b: Side) -> list[dict[str, Any]]:
    """The entries of the two experiments' stored environments that differ (package versions
    flattened as ``packages.numpy``)."""
    def flat(side: Side) -> dict[str, Any]:
        environment = side.provenance.get("environment") or {}
        out = {key: value for key, value in environment.items() if key != "packages"}
        out.update({f"packages.{name}": version
                    for name, version in (environment.get("packages") or {}).items()})
        return out
    ours, theirs = flat(a), flat(b)
    return [{"key": key, "a": ours.get(key), "b": theirs.get(key)}
            for key in sorted(set(ours) | set(theirs)) if ours.get(key) != theirs.get(key)]


# -- the whole comparison ------------------------------------------------------------------------


def rebuild_plan(a: Side, b: Side, rows: RowComparison, evaluation_differs: bool,
                 asked: int | None) -> tuple[int, bool] | str:
    """(generation, whether the final evaluation) to rebuild to, or why there is none to."""
    planned = min(a.run["generations"], b.run["generations"])
    if asked is not None:
        if asked >= planned:
            raise DiffInputError(f"--generation {asked}: the runs have generations 0 to "
                                 f"{planned - 1} (choose one of them)")
        return asked, False
    if rows.first is not None:
        return rows.first, False
    if evaluation_differs and a.run["generations"] == b.run["generations"]:
        return a.run["generations"], True
    if evaluation_differs:
        return "their evaluations follow different generation counts: not rebuilt"
    return "the rows both runs have are equal: nothing to rebuild"


def diff_report(a: Side, b: Side, rebuild: bool = True, generation: int | None = None,
                progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """The whole comparison as one dict (the --json output; diff_output.py prints it)."""
    from bfc.common.version import code_version

    rows = compare_rows(a.rows, b.rows)
    evaluation = compare_evaluations(a.evaluation, b.evaluation)
    notes = []
    if rows.only_a or rows.only_b:
        notes.append(f"run A has {len(a.rows)} generations rows and run B {len(b.rows)}: "
                     f"only the {rows.compared} both have are compared")
    equal = rows.first is None and not evaluation and not rows.only_a and not rows.only_b
    report: dict[str, Any] = {
        "equal": equal,
        "run_a": a.summary(), "run_b": b.summary(),
        "rows": {"compared": rows.compared, "only_a": len(rows.only_a),
                 "only_b": len(rows.only_b), "first_differing_generation": rows.first,
                 "columns": [asdict(column) for column in rows.columns]},
        "first_rows": first_rows(a, b, rows.first),
        "evaluation": evaluation,
        "config_differences": config_differences(a, b),
        "code_versions": {"a": a.run.get("code_version"), "b": b.run.get("code_version"),
                          "this_code": code_version()},
        "environment_differences": environment_differences(a, b),
        "notes": notes,
        "rebuild": None,
    }
    if not rebuild or (equal and generation is None):
        return report
    plan = rebuild_plan(a, b, rows, bool(evaluation), generation)
    if isinstance(plan, str):
        report["rebuild"] = {"skipped": plan}
        return report
    report["rebuild"] = section = rebuild_section(a, b, plan[0], plan[1], progress)
    if section.get("earliest") or section.get("stored_rows_not_computed"):
        report["equal"] = False  # equal rows, but not inside (or not this code's rows)
    return report


#: steps of a rebuild worth a progress bar (a few ms each)
PROGRESS_FROM = 200


@contextmanager
def rebuild_progress(wanted: bool) -> Iterator[Callable[[int, int], None] | None]:
    """A progress callback drawing a rich bar on stderr for a long rebuild (a terminal's
    only); None when not ``wanted``."""
    if not wanted:
        yield None
        return
    from rich.console import Console
    from rich.progress import Progress

    console = Console(stderr=True)
    if not console.is_terminal:
        yield None
        return
    bar: dict[str, Any] = {}

    def update(done: int, total: int) -> None:
        if total < PROGRESS_FROM:
            return
        if not bar:
            bar["progress"] = Progress(console=console, transient=True)
            bar["progress"].start()
            bar["task"] = bar["progress"].add_task("rebuilding both runs", total=total)
        bar["progress"].update(bar["task"], completed=done)

    try:
        yield update
    finally:
        if bar:
            bar["progress"].stop()


def rebuild_section(a: Side, b: Side, generation: int, evaluation: bool,
                    progress: Callable[[int, int], None] | None) -> dict[str, Any]:
    """Both runs rebuilt from their stored configs to ``generation`` (diff_rebuild.py), or
    why they cannot be (a config this code cannot read)."""
    from bfc.coordinator.critics import variant
    from bfc.coordinator.results import diff_rebuild
    from bfc.coordinator.store.run_config import config_from_json

    configs = {}
    for side in (a, b):
        try:
            configs[side.label] = config_from_json(side.run["config"] or "")
            variant(configs[side.label].variant)
        except (TypeError, ValueError, KeyError, BfcError) as error:
            return {"skipped": f"run {side.run_id}'s stored config does not fit this code "
                               f"({error}): not rebuilt"}
    result = diff_rebuild.rebuild(configs["A"], a.rows, configs["B"], b.rows, generation,
                                  evaluation, progress)
    return diff_rebuild.result_dict(result, {"A": a.run_id, "B": b.run_id})


def first_rows(a: Side, b: Side, generation: int | None) -> list[dict[str, Any]]:
    """The columns of the first differing generation's rows that differ, A and B exactly."""
    if generation is None:
        return []
    row_a, row_b = a.rows[generation], b.rows[generation]
    return [{"column": column, "a": value_text(row_a.get(column)),
             "b": value_text(row_b.get(column))}
            for column in ROW_COLUMNS if not same_bits(row_a.get(column), row_b.get(column))]
