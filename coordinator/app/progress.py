"""Progress of long runs on the terminal (rich), and plain log lines when not a terminal.

The line is laid out for the terminal's width (:func:`layout`): the bar shrinks first, and
what does not fit beside it (workers, score) goes on a second line, so the count, the rate,
the elapsed time and the ETA are always shown. The score is smoothed: each run's mean logged
score over its last 100 generations, averaged over the runs (one episode is too noisy). It
is shown only when the runs form one arm (one variant at one setting of every parameter): a
mean over several arms would mean nothing, so the line then points to ``bfc-results table``.
At the end, :func:`summary_lines` names each run by its arm (common/arms.py) and seed, gives
each arm's mean converged score with its 95 % t interval, and the next command to run.
"""

from __future__ import annotations

import os
import shlex
import textwrap
import time
from collections.abc import Callable
from pathlib import Path
from types import TracebackType

from rich.console import Console, ConsoleOptions, RenderResult
from rich.live import Live
from rich.spinner import Spinner
from rich.text import Text

from bfc.common.arms import SETTING_KEYS, arm_labels, readable_settings_of, run_name
from bfc.common.constants import CONVERGED_WINDOW
from bfc.coordinator.critics import table_rank
from bfc.coordinator.service.status import ProgressSnapshot
from bfc.coordinator.store.reads import RECENT_WINDOW, run_summaries
from bfc.coordinator.store.results_store import open_database
from bfc.coordinator.warm_up import warm_up

MIN_BAR = 20
SCORE_SECONDS = 2.0  #: how often the smoothed score is read back from the database


def clock(seconds: float | None) -> str:
    if seconds is None:
        return "-:--:--"
    seconds = int(max(0, seconds))
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


def layout(width: int, done: int, total: int, rate: float | None, elapsed: float,
           workers: str, score: str) -> list[str]:
    """The progress display's lines for a terminal ``width`` columns wide (bar as ``#``)."""
    fraction = done / total if total else 1.0
    eta = (total - done) / rate if rate else None
    rate_text = "- gen/s" if rate is None else f"{rate:.0f} gen/s"
    core = (f"{done}/{total} {fraction:4.0%}  {rate_text}  {clock(elapsed)} elapsed, "
            f"ETA {clock(eta)}")
    extra = f"{workers}  {score}"
    label = "generations "
    for pieces in ((label, core, "  " + extra), (label, core, ""), ("", core, "")):
        room = width - len(pieces[0]) - len(pieces[1]) - len(pieces[2]) - 2
        if room >= MIN_BAR or pieces[0] == "":
            bar_width = max(0, min(room, 60 if pieces[2] else room))
            filled = round(bar_width * fraction)
            bar = "#" * filled + "-" * (bar_width - filled)
            first = f"{pieces[0]}{bar} {core}{pieces[2]}" if bar_width else core
            lines = [first[:width]]
            if not pieces[2]:
                lines += [part[:width] for part in _wrap(extra, workers, score, width)]
            return lines
    raise AssertionError("unreachable")


def _wrap(extra: str, workers: str, score: str, width: int) -> list[str]:
    return [extra] if len(extra) <= width else [workers, score]


class _View:
    """The live renderable: laid out at each refresh for the console's current width."""

    def __init__(self) -> None:
        self.lines: Callable[[int], list[str]] = lambda width: []

    def __rich_console__(self, console: Console, options: ConsoleOptions) -> RenderResult:
        for index, line in enumerate(self.lines(options.max_width)):
            if index == 0:
                yield _styled_bar(line)
            else:
                yield Text(line, style="bold yellow" if line.startswith("paused:") else "")


def _styled_bar(line: str) -> Text:
    """The first line with its ``#``/``-`` bar drawn as a coloured rule."""
    label = "generations " if line.startswith("generations ") else ""
    rest = line[len(label):]
    bar = rest[: len(rest) - len(rest.lstrip("#-"))]
    if not bar or not rest[len(bar):].startswith(" "):
        return Text(line)
    return Text.assemble(label, ("━" * bar.count("#"), "bold magenta"),
                         ("━" * bar.count("-"), "grey35"), rest[len(bar):])


class ProgressDisplay:
    """Every generation of every run on one bar, with rate, elapsed time, ETA, workers and the
    smoothed score."""

    def __init__(
        self, run_ids: list[int], total: int, baseline: int, enabled: bool, experiment_id: str,
        listen: str, db_path: Path, recent_score: Callable[[], float | None] | None = None,
        paused: Callable[[], str | None] | None = None,
    ) -> None:
        """``total``: generations of every run; ``baseline``: those already stored when this
        process started (resume), which are not this process's rate; ``paused``: a line
        while writes are paused (the database is locked or full), else None."""
        self.run_ids = run_ids
        runs = run_ids
        self.enabled = enabled
        self.console = Console(stderr=True)
        self.total = total
        self.baseline = baseline
        self._recent_score = recent_score
        self._paused = paused
        self._paused_said = 0.0
        self._score: float | None = None
        self._score_read = -1e9
        self._started = time.monotonic()
        self._last_line = 0.0
        self._live: Live | None = None
        self._view = _View()
        self._first_said = False
        if enabled:
            resumed = f", {self.baseline} generations restored" if self.baseline else ""
            self.console.print(
                f"[bold]bfc[/] experiment {experiment_id}: {len(runs)} run(s){resumed}, "
                f"listening on {listen}, results in {db_path}"
            )

    def __enter__(self) -> ProgressDisplay:
        self._started = time.monotonic()
        if self.enabled and self.console.is_terminal:
            self._live = Live(self._view, console=self.console, refresh_per_second=4)
            self._live.start()
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        value: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        if self._live is not None:
            self._live.stop()

    def rate(self, done: int, now: float | None = None) -> float | None:
        """Generations per second computed by this process (restored ones do not count)."""
        elapsed = (time.monotonic() if now is None else now) - self._started
        new = done - self.baseline
        return new / elapsed if new > 0 and elapsed > 0 else None

    def update(self, progress: ProgressSnapshot) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        done = sum(progress.done.values())
        self.total = max(self.total, sum(progress.total.values()))  # a study adds runs
        if not self._first_said and done > self.baseline:
            self._first_said = True
            since = seconds_since_start()
            self.console.print(f"first generation {since:.1f} s after the command started"
                               if since is not None else "first generation done",
                               markup=False, highlight=False)
        if self._recent_score is not None and now - self._score_read >= SCORE_SECONDS:
            self._score_read = now
            self._score = self._recent_score()
        score = "-" if self._score is None else f"{self._score:.2f}"
        workers = f"workers {progress.local_threads} local + {progress.workers} remote"
        if progress.members:
            workers += f", {len(progress.members) + 1} coordinator processes"
        score_text = (f"score {score} (mean of last {RECENT_WINDOW} gen, over runs)"
                      if self._recent_score is not None
                      else "scores per variant: bfc-results table")
        rate = self.rate(done, now)
        paused = self._paused() if self._paused is not None else None
        study = study_line(progress.decisions)

        def lines(width: int) -> list[str]:
            elapsed = time.monotonic() - self._started
            shown = layout(width, done, self.total, rate, elapsed, workers, score_text)
            return shown + ([study[:width]] if study else []) + (
                [paused[:width]] if paused else [])

        self._view.lines = lines
        if self._live is None and (now - self._last_line >= 10.0 or done == self.total):
            self._last_line = now
            self.console.print(_plain(done, self.total, rate, now - self._started, workers,
                                      score_text))
        if self._live is None and paused and now - self._paused_said >= 10.0:
            self._paused_said = now
            self.console.print(paused)

    def summary(self, db_path: Path) -> None:
        """Each run's converged score (method §5.2: mean of the last 250 logged scores), then
        each arm's (:func:`summary_lines`), laid out for the console's width."""
        if not self.enabled:
            return
        for line in summary_lines(db_path, self.run_ids, self.console.width):
            self.console.print(line, markup=False, highlight=False)


def study_line(decisions: list) -> str | None:
    """``study: 6 of 10 comparisons decided, 4 undecided (running to 7 seeds)``."""
    if not decisions:
        return None
    decided = sum(1 for decision in decisions if decision["state"] != "undecided")
    going = sorted({decision["needs"] for decision in decisions if decision["needs"]})
    running = (f" (running to {', '.join(map(str, going))} seeds)" if going else "")
    return (f"study: {decided} of {len(decisions)} comparisons decided, "
            f"{len(decisions) - decided} undecided{running}")


def summary_lines(db_path: Path, run_ids: list[int], width: int = 80) -> list[str]:
    """The end of a sweep, wrapped at words to ``width`` columns: one line per run, named by
    its arm (common/arms.py: the variant and the settings that differ among ``run_ids``) and
    seed; one line per arm, with its completed runs and the mean of their converged scores
    ± the 95 % t interval over runs (method §5.2, as ``bfc-results table`` computes it); and
    the command that shows the table."""
    from bfc.coordinator.results.statistics import t_interval  # the results' one statistics

    db = open_database(db_path)
    try:
        configs = {row["id"]: row["config"] for row in db.query("select id, config from runs")}
        wanted = set(run_ids)
        runs = [{**row, "settings": readable_settings_of(row, configs.get(row["run_id"]))}
                for row in run_summaries(db) if row["run_id"] in wanted]
    finally:
        db.close()
    labels = arm_labels(runs)
    lines = [f"per run: status generations/planned: converged score (mean of the last "
             f"{CONVERGED_WINDOW})"] if runs else []
    for row in runs:
        score = row["converged_score"]
        lines.append(
            f"run {row['run_id']}: {run_name(labels[row['run_id']], row['seed'])}, "
            f"{row['status']} {row['generations']}/{row['generations_planned']}: "
            f"{'n/a' if score is None else f'{score:.3f}'}")
    arms: dict[str, list[dict]] = {}
    # in bfc-results table's order: Table 1's variants, then the settings
    for row in sorted(runs, key=lambda row: (table_rank(row["variant"]), row["variant"], [
            row["settings"][key] for key in SETTING_KEYS])):
        arms.setdefault(labels[row["run_id"]], []).append(row)
    if arms:
        lines.append("per arm: runs completed, mean converged score ± 95 % t interval over runs")
    for label, members in arms.items():
        scores = [row["converged_score"] for row in members
                  if row["status"] == "completed" and row["converged_score"] is not None]
        completed = sum(row["status"] == "completed" for row in members)
        mean, half = t_interval(scores)
        shown = ("no converged score" if mean is None
                 else f"{mean:.2f}" + (" (1 run: no interval)" if half is None
                                       else f" ± {half:.2f}"))
        lines.append(f"  {label}: {completed}/{len(members)} completed, {shown}")
    wrapped = [part for line in lines for part in _wrapped(line, width)]
    command = f"bfc-results table --db {shlex.quote(str(db_path))}"
    # the command whole, to be copied: on its own line if it does not fit beside "next:"
    return wrapped + ([f"next: {command}"] if len(command) + 6 <= width
                      else ["next:", command])


def _wrapped(line: str, width: int) -> list[str]:
    """``line`` broken at spaces to ``width`` columns (a word longer than that stays whole),
    the continuation indented under the line's own indent."""
    indent = " " * (len(line) - len(line.lstrip(" ")) + 4)
    return textwrap.wrap(line, max(width, 20), subsequent_indent=indent,
                         break_long_words=False, break_on_hyphens=False) or [""]


def _plain(done: int, total: int, rate: float | None, elapsed: float, workers: str,
           score: str) -> str:
    rate_text = "-" if rate is None else f"{rate:.0f}"
    eta = clock((total - done) / rate if rate else None)
    return (f"{done}/{total} generations, {rate_text} gen/s, {clock(elapsed)} elapsed, "
            f"ETA {eta}, {workers}, {score}")


def seconds_since_start() -> float | None:
    """Seconds since this process started (Linux's /proc), for the first-generation line."""
    try:
        fields = Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()
        uptime = float(Path("/proc/uptime").read_text().split()[0])
        return uptime - int(fields[19]) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


class _WarmUpView:
    def __init__(self) -> None:
        self.spinner = Spinner("dots")
        self.started = time.monotonic()
        self.what = "loading"

    def __rich_console__(self, console: Console, options: ConsoleOptions) -> RenderResult:
        elapsed = time.monotonic() - self.started
        self.spinner.text = Text(
            f"{self.what}, {elapsed:.0f} s (compiled on the first start, on every core; "
            "later starts load them from numba's cache in seconds)"[:max(20, options.max_width - 2)]
        )
        yield self.spinner


def compile_line(done: int, total: int, running: list[str], compiling: bool = True) -> str:
    """The compile progress: ``compiling kernels: 3 of 7 (critics of X, CEM update)``."""
    text = f"{'compiling' if compiling else 'loading'} kernels: {done} of {total}"
    return f"{text} ({', '.join(running)})" if running else text


def warm_up_with_status(variants: list[str], enabled: bool, domains: list | None = None
                        ) -> None:
    """:func:`bfc.coordinator.warm_up.warm_up` with a spinner, the groups compiling (on
    stderr, on one line) and the time."""
    console = Console(stderr=True)
    if not enabled:
        warm_up(variants, domains=domains)
        return
    view = _WarmUpView()
    said: list[str] = []

    def on_progress(done: int, total: int, running: list[str], compiling: bool) -> None:
        view.what = compile_line(done, total, running, compiling)
        if not console.is_terminal and compiling and running and running != said:
            said[:] = running
            console.print(view.what, markup=False, highlight=False)

    if console.is_terminal:
        with Live(view, console=console, refresh_per_second=8, transient=True):
            warm_up(variants, on_progress, domains)
    else:
        warm_up(variants, on_progress, domains)
    console.print(f"kernels ready in {time.monotonic() - view.started:.1f} s")
