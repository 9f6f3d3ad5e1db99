"""The page and replay commands of ``bfc-results``: report, serve, replay, rebuild-db.

Registered on cli.py's app by :func:`register`, so that cli.py keeps only its table commands.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from bfc.common.errors import BfcError
from bfc.common.version import examples
from bfc.coordinator.results.opening import (
    check_out,
    chosen_variants,
    fail,
    open_reader,
    where_filters,
)
from bfc.coordinator.store.reads import ResultsReader

DbOption = Annotated[Path, typer.Option(help="Results database (SQLite).")]
WindowOption = Annotated[int, typer.Option(min=1, help="Moving-average window (generations).")]


def _open(db: Path) -> ResultsReader:
    return open_reader(db)


def report(
    out: Annotated[Path, typer.Option(help="HTML file to write.")] = Path("report.html"),
    db: DbOption = Path("results.db"),
    window: WindowOption = 100,
    include_unfinished: Annotated[
        bool, typer.Option(help="Count runs that are not completed too.")] = False,
    replay: Annotated[list[Path] | None, typer.Option(
        metavar="FILE", help="Also show this replay (a JSON file of `bfc-results replay --out "
        "X.json`); repeatable.")] = None,
    where: Annotated[list[str] | None, typer.Option(
        "--where", metavar="KEY=VALUE", help="Only runs with this setting, e.g. "
        "domain.coupling=3 or sensing=corrected (repeatable; all must hold).")] = None,
    variant: Annotated[list[str] | None, typer.Option(
        metavar="NAME",
        help="Only these variants (names or comma-separated lists; repeatable).")] = None,
) -> None:
    """Write the results as one self-contained HTML page.

    Inline CSS, SVG and script, no network: the table, the curves with a toggle per variant,
    each variant's runs, critic F against G and critic error, paired comparisons, replays, and
    the commands, code versions and machines. NULL, NaN and +-inf values are left out of every
    mean and curve (n/a where none is left)."""
    from bfc.coordinator.results import report as results_report
    from bfc.coordinator.results import report_html
    from bfc.coordinator.results.replay import read_json

    check_out(out)
    filters = where_filters(where)
    chosen = chosen_variants(variant)
    database = _open(db)
    page = results_report.gather(database, window, include_unfinished, where=filters,
                                 only_variants=chosen)
    for path in replay or []:
        page["replays"].append(read_json(path))
    out.write_text(report_html.render(page))
    arms, replays = len(page["variants"]), len(page["replays"])
    typer.echo(f"wrote {out} ({out.stat().st_size:,} bytes, {arms} "
               f"{'arm' if arms == 1 else 'arms'}, {replays} "
               f"{'replay' if replays == 1 else 'replays'})")


def serve(
    db: DbOption = Path("results.db"),
    port: Annotated[int, typer.Option(min=0, max=65535, help="TCP port (0: any free).")] = 8765,
    host: Annotated[str, typer.Option(
        help="Address to listen on; anything but 127.0.0.1 shows the page to the network."
    )] = "127.0.0.1",
    window: WindowOption = 100,
    rebuild_seconds: Annotated[float, typer.Option(
        min=1.0, help="Rebuild the page at most this often (while the database changes).")] = 30.0,
    refresh_seconds: Annotated[float, typer.Option(
        min=0.5, help="How often the page polls the progress.")] = 5.0,
) -> None:
    """Serve the report page live, with each run's progress.

    A standard library HTTP server on a read-only database; the page shows this machine's
    coordinator and worker processes too, and updates its table, curves and comparisons in
    place. A database that does not exist yet is waited for: start the sweep after."""
    from bfc.coordinator.results.serve import serve as run_server

    if not db.exists() and not db.parent.is_dir():
        fail(f"--db {db}: the folder {db.parent} does not exist, so the database cannot "
             f"appear there; create it first (mkdir -p {db.parent}) or choose another --db")
    if db.exists():
        _open(db).close()  # not a bfc database: one line, exit 2
    if host not in ("127.0.0.1", "localhost", "::1"):
        typer.echo(f"warning: listening on {host}: anyone who can reach this machine can read "
                   "the results page (there is no authentication)", err=True)
    try:
        run_server(db, host, port, window, rebuild_seconds, refresh_seconds)
    except KeyboardInterrupt:
        typer.echo("stopped")


def replay(
    run_id: Annotated[int, typer.Argument(help="Run id (see `bfc-results runs`).")],
    out: Annotated[Path, typer.Option(
        help="episode.gif (one frame per step), .png (a strip of frames), .svg or .json.")],
    db: DbOption = Path("results.db"),
    generation: Annotated[int | None, typer.Option(
        help="Replay exactly this generation's logging episode (default: of the last 5 "
        "stored, the one with the highest logged score, ties to the latest; docs/method.md "
        "§5.2).")
    ] = None,
    final: Annotated[bool, typer.Option(
        "--final", help="Sample a team from the run's final distributions instead.")] = False,
    sample_seed: Annotated[int, typer.Option(
        min=0, help="With --final: which sample (recorded on the picture).")] = 0,
) -> None:
    """Draw one episode of a run.

    The grid, POIs, rovers and trails, captures and targets. Without --generation or
    --final: of the run's last 5 stored logging episodes, the one with the highest logged
    score, and its title says so."""
    from bfc.coordinator.results import replay as replays
    from bfc.coordinator.results import replay_draw

    if final and generation is not None:
        raise typer.BadParameter("give --generation or --final, not both")
    check_out(out)
    database = _open(db)
    try:
        shown = (replays.replay_final(database, run_id, sample_seed) if final
                 else replays.replay_generation(database, run_id, generation))
    except BfcError as error:  # no such run or generation: bad input, exit 2
        fail(str(error))
    if out.suffix.lower() == ".json":
        replays.write_json(shown, out)
    else:
        try:
            replay_draw.write(shown.episode, out, shown.title())
        except ValueError as error:
            raise typer.BadParameter(str(error), param_hint="--out") from None
    stored = "" if shown.stored_score is None else f", stored score {shown.stored_score:g}"
    typer.echo(f"wrote {out}: {shown.title()}, G = {shown.episode.score}{stored}")


def rebuild_db(
    out: Annotated[Path, typer.Option(help="Database to create (must not exist).")],
    runs: Annotated[Path, typer.Option(help="runs CSV (docs/results/*-runs.csv).")],
    scores: Annotated[Path, typer.Option(help="scores CSV, may be .gz.")],
    evaluations: Annotated[Path | None, typer.Option(help="evaluations CSV.")] = None,
    command: Annotated[str, typer.Option(help="The sweep's command, for the record.")] = "",
    code_version: Annotated[str, typer.Option(help="The sweep's code version.")] = "",
    host: Annotated[str, typer.Option(help="The sweep's machine.")] = "",
    replays: Annotated[Path | None, typer.Option(
        help="Stored logging teams to load (JSON, docs/results/published-replays.json).")
    ] = None,
    study: Annotated[Path | None, typer.Option(
        help="A study's [decide] design to store (JSON, deploy/examples/seed-study-design.json)."
    )] = None,
) -> None:
    """Rebuild a results database from a sweep's committed CSVs.

    The scores (and the other generations columns the scores CSV has), the evaluations and,
    with --replays, stored logging teams; no checkpoints."""
    from bfc.coordinator.store.csv_import import rebuild

    try:
        counts = rebuild(out, runs, scores, evaluations, command, code_version, host,
                         replays=replays, study=study)
    except BfcError as error:
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(2) from None
    typer.echo(f"wrote {out}: " + ", ".join(f"{v:,} {k}" for k, v in counts.items()))


def register(app: typer.Typer) -> None:
    app.command(epilog=examples("bfc-results report --out report.html"))(report)
    app.command(epilog=examples("bfc-results serve --port 8765"))(serve)
    app.command(epilog=examples("bfc-results replay 1 --out episode.gif",
                                "bfc-results replay 1 --final --out final.svg"))(replay)
    app.command("rebuild-db", epilog=examples(
        "bfc-results rebuild-db --out sweep.db --runs runs.csv --scores scores.csv"
    ))(rebuild_db)
