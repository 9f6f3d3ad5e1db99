"""``bfc-results serve``: the report page, live, from the standard library's HTTP server.

- The database is opened read-only (``mode=ro``, reads.open_read_only) on each rebuild, so a
  reader never takes a write lock and WAL lets the coordinator commit meanwhile.
- The page data (page_data.py: the table, the curves, the comparisons and the HTML fragments of
  the parts that change) is rebuilt on a background thread, only when the runs' progress
  changed and at most every ``rebuild_seconds`` (and every 10 x the last rebuild's time: at
  most 10 % of a core), from one read transaction; requests are answered from the last build,
  so many open tabs cost nothing more.
- ``/data.json`` serves that data; the page (report.js) fetches it when ``progress.json`` names
  a new data version and replaces its fragments in place: no reload, the user's toggles, opened
  sections and scroll position stay.
- A database that does not exist yet is waited for: the page says so (by file name) and turns
  into the report once the database has runs.
- The process lowers its own priority (nice 10): on a shared machine the coordinator and the
  workers get the CPU first.
- ``progress.json`` (polled by the page) reads only the ``runs`` and ``events`` tables, and
  lists this machine's bfc coordinator and worker processes from /proc.
"""

from __future__ import annotations

import json
import os
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

from bfc.common.arms import arm_labels, settings_of
from bfc.common.errors import StorageError
from bfc.coordinator.results import page_data, report, report_html
from bfc.coordinator.store import health
from bfc.coordinator.store.reads import open_read_only


def _option(arguments: list[str], name: str) -> str | None:
    for index, argument in enumerate(arguments):
        if argument == name and index + 1 < len(arguments):
            return arguments[index + 1]
        if argument.startswith(name + "="):
            return argument.split("=", 1)[1]
    return None


def arm_labels_of(runs: list[dict[str, Any]], configs: dict[int, str]) -> dict[int, str]:
    """run id -> the arm of each progress row (the variant and the settings that differ
    among the database's runs, common/arms.py), so two runs of one seed in a grid are told
    apart on the page as in ``bfc-results runs``."""
    entries = [{"run_id": run["run_id"], "variant": run["variant"],
                "settings": settings_of({"sensing": run["sensing"],
                                         "generations_planned": run["generations"]},
                                        configs.get(run["run_id"]))} for run in runs]
    return arm_labels(entries)


def with_arm_labels(runs: list[dict[str, Any]], configs: dict[int, str]) -> None:
    """Each progress row gains ``label``, its arm (:func:`arm_labels_of`)."""
    labels = arm_labels_of(runs, configs)
    for run in runs:
        run["label"] = labels[run["run_id"]]


def sweep_processes(db: Path, experiment_ids: set[str]) -> list[dict[str, Any]]:
    """The coordinators of ``db`` on this machine, and the workers connected to them (same
    endpoint as a coordinator's --listen, or one of the database's experiment ids)."""
    target = db.resolve()
    every = bfc_processes()
    coordinators, endpoints = [], set()
    for process in every:
        if process["kind"] != "coordinator":
            continue
        path = _option(process["arguments"], "--db") or "results.db"
        try:
            resolved = (Path(os.readlink(f"/proc/{process['pid']}/cwd")) / path).resolve()
        except OSError:
            continue
        if resolved == target:
            coordinators.append(process)
            endpoints.add(_option(process["arguments"], "--listen"))
    workers = [p for p in every if p["kind"] == "worker" and (
        _option(p["arguments"], "--connect") in endpoints
        or _option(p["arguments"], "--experiment") in experiment_ids)]
    return [{k: v for k, v in p.items() if k != "arguments"} for p in coordinators + workers]


def bfc_processes() -> list[dict[str, Any]]:
    """This machine's bfc-coordinator and bfc-worker processes (Linux /proc)."""
    found = []
    ticks = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    page = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096
    for entry in Path("/proc").glob("[0-9]*"):
        try:
            arguments = (entry / "cmdline").read_bytes().decode().split("\0")
            command = " ".join(arguments).strip()
            if "bfc-coordinator" in command or "bfc.coordinator.app" in command:
                kind = "coordinator"
            elif "bfc-worker" in command or "bfc.workers.cli" in command:
                kind = "worker"
            else:
                continue
            stat = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            rss = int((entry / "statm").read_text().split()[1]) * page
        except (OSError, IndexError, ValueError):
            continue
        found.append({"kind": kind, "pid": int(entry.name), "command": command[:160],
                      "arguments": arguments,
                      "cpu_seconds": (int(stat[11]) + int(stat[12])) / ticks,
                      "rss_mb": rss / 2**20})
    return sorted(found, key=lambda p: (p["kind"], p["pid"]))


def workers_from_events(events: list[dict[str, Any]]) -> str:
    """Remote workers by their last join or loss event."""
    last: dict[str, str] = {}
    for event in reversed(events):  # oldest first
        if event["kind"] in ("worker_joined", "worker_lost") and event["worker_id"]:
            last[event["worker_id"]] = event["kind"]
    joined = sorted(w for w, kind in last.items() if kind == "worker_joined")
    lost = sorted(w for w, kind in last.items() if kind == "worker_lost")
    return (f"remote workers joined: {', '.join(joined) or 'none'}"
            + (f"; lost: {', '.join(lost)}" if lost else "")
            + " (rollout threads inside the coordinator do not announce themselves)")


def waiting_line(db: Path, reason: str = "missing") -> str:
    """What the page says while ``db`` cannot be shown yet (by file name only): ``missing``,
    ``not_bfc`` (there, but no bfc tables yet: the coordinator is creating it) or ``no_runs``."""
    name = db.name
    fix = f"start the sweep with bfc-coordinator start --db {name}"
    return {"missing": f"waiting for {name}: {fix}",
            "not_bfc": f"waiting for {name}: it is not a bfc database yet ({fix})",
            "no_runs": f"waiting for {name}: it has no runs yet ({fix})"}[reason]


def empty_page(db: Path, window: int) -> dict[str, Any]:
    """A page dict (report.gather's keys) with nothing in it: the page of a database that
    does not exist yet, whose fragments the data fills in once it does."""
    return {"database": db.name, "window": window, "table": [], "curves": [],
            "curves_chart": "", "variants": [], "comparisons": [], "experiments": [],
            "configs": [], "code_versions": [], "replays": []}


class LivePage:
    """The served page, its data (page_data.py) and the progress numbers, shared by the
    request threads.

    Each rebuild reads the database in one read transaction (one snapshot): the table, the
    curves, the sections and the data version all come from the same moment, which the data
    carries as ``as_of`` (seconds since the epoch). ``progress.json`` says whether the
    database has changed since (``current``), so the page can say how old its table is."""

    def __init__(self, db: Path, window: int, rebuild_seconds: float, refresh_seconds: float):
        self.db, self.window = db, window
        self.rebuild_seconds, self.refresh_seconds = rebuild_seconds, refresh_seconds
        self.lock = threading.Lock()
        self.version: tuple | None = None  # the database's data_version at the last build
        self.data: dict[str, Any] | None = None  # the last build's page data, with fragments
        self.data_json = b""
        self.waiting: str | None = None
        self.built_at = 0.0
        self.build_seconds = 0.0
        self._previous: dict[int, tuple[float, int]] = {}
        self._rates: dict[int, float] = {}
        self._arm_labels: dict[int, str] = {}  # run id -> its arm, for the progress rows
        self._wait("missing" if not db.exists() else "no_runs")

    def _wait(self, reason: str) -> None:
        """Show the waiting page (only until the first build: a built page stays)."""
        if self.data is not None:
            return
        line = waiting_line(self.db, reason)
        page = empty_page(self.db, self.window)
        data = page_data.page_data(page, report_html.fragments(page))
        html = report_html.render(page, live=True, refresh_seconds=self.refresh_seconds,
                                  data=data, waiting=line)
        body = json.dumps({**data, "waiting": line, "as_of": None, "replays": []})
        with self.lock:
            self.html, self.waiting, self.data_json = html, line, body.encode()

    def wait_due(self) -> float:
        """Seconds between rebuilds: a rebuild that took b seconds waits 10 b at least, so the
        page never costs more than 10 % of a core."""
        return max(self.rebuild_seconds, 10 * self.build_seconds)

    def rebuild_if_due(self) -> None:
        if not self.db.exists():
            self._wait("missing")
            return
        try:
            reader = open_read_only(self.db)
        except StorageError:
            self._wait("not_bfc")
            return
        try:
            version = reader.data_version()
            if version == self.version or time.monotonic() - self.built_at < self.wait_due():
                return
            if not version[0]:
                self._wait("no_runs")
                return
            started = time.monotonic()
            reader.db.execute("begin")  # one snapshot for everything below
            version = reader.data_version()
            as_of = time.time()
            page = report.gather(reader, self.window, include_unfinished=True)
            data = {**page_data.page_data(page, report_html.fragments(page)), "as_of": as_of}
            html = report_html.render(page, live=True, refresh_seconds=self.refresh_seconds,
                                      data=data)
            body = json.dumps({**data, "replays": page_data.replays_by_file_name(
                page["replays"])}, allow_nan=False).encode()
        finally:
            reader.close()
        with self.lock:
            self.html, self.version, self.data, self.data_json = html, version, data, body
            self.waiting = None
            self.built_at = time.monotonic()
            self.build_seconds = self.built_at - started

    def progress(self) -> dict[str, Any]:
        try:
            reader = open_read_only(self.db)
            try:
                reader.db.execute("begin")  # the runs and their version of one moment
                runs = reader.progress()
                # a run's config never changes: read the configs only when runs are added
                if set(self._arm_labels) != {run["run_id"] for run in runs}:
                    self._arm_labels = arm_labels_of(runs, reader.run_configs())
                for run in runs:
                    run["label"] = self._arm_labels[run["run_id"]]
                version = reader.data_version()
                events = reader.events(500)
                experiment_ids = {e["id"] for e in reader.experiments()}
            finally:
                reader.close()
        except Exception as error:  # not there yet, or being created: SQLite's errors too
            if not isinstance(error, StorageError) and health.storage_error(
                    error, self.db) is None:
                raise
            with self.lock:
                waiting = self.waiting or f"{self.db.name} cannot be read now"
            return self._answer([], [], [], waiting, None)
        now = time.monotonic()
        with self.lock:
            for run in runs:
                before = self._previous.get(run["run_id"])
                if before is not None and now - before[0] >= 2.0:
                    self._rates[run["run_id"]] = (run["generations_done"] - before[1]) / (
                        now - before[0])
                if before is None or now - before[0] >= 2.0:
                    self._previous[run["run_id"]] = (now, run["generations_done"])
                run["rate"] = (self._rates.get(run["run_id"], 0.0) if run["status"] == "running"
                               else 0.0)  # a finished run makes no progress any more
            waiting = self.waiting
        if waiting is not None and runs and self.data is None:
            waiting += "; the first page is being built"
        return self._answer(runs, events, sweep_processes(self.db, experiment_ids), waiting,
                            version)

    def _answer(self, runs: list[dict[str, Any]], events: list[dict[str, Any]],
                processes: list[dict[str, Any]], waiting: str | None,
                version: tuple | None) -> dict[str, Any]:
        with self.lock:
            data = self.data
            built, build = self.version, self.build_seconds
        done = sum(run["generations_done"] for run in runs)
        planned = sum(run["generations"] for run in runs)
        running = sum(run["status"] == "running" for run in runs)
        rate = sum(run["rate"] for run in runs)
        summary = (f"{done:,} of {planned:,} generations ({100 * done / max(planned, 1):.1f} %), "
                   f"{running} runs running, {rate:.1f} generations/s; page rebuilt in "
                   f"{build:.1f} s at most every {self.wait_due():.0f} s")
        return {"waiting": waiting, "page_ready": data is not None,
                "data_version": None if data is None else data["version"],
                "data_as_of": None if data is None else data["as_of"],
                "current": data is not None and version == built,
                "rebuild_seconds": round(self.wait_due(), 1),
                "summary": waiting or summary if not runs else summary, "runs": runs,
                "processes": processes, "workers": workers_from_events(events)}


def _handler(live: LivePage):
    class Handler(BaseHTTPRequestHandler):
        def do_GET(self) -> None:  # noqa: N802 (the standard library's name)
            path = self.path.split("?", 1)[0]
            if path in ("/", "/index.html"):
                with live.lock:
                    html = live.html
                now = json.dumps(live.progress()).replace("</", "<\\/")
                body = html.replace(report_html.LIVE_PLACEHOLDER, now, 1).encode()
                kind = "text/html; charset=utf-8"
            elif path == "/progress.json":
                body, kind = json.dumps(live.progress()).encode(), "application/json"
            elif path == "/data.json":
                with live.lock:
                    body = live.data_json
                kind = "application/json"
            else:
                self.send_error(404)
                return
            self.send_response(200)
            self.send_header("Content-Type", kind)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, format: str, *args: Any) -> None:  # quiet
            return

    return Handler


def serve(db: Path, host: str, port: int, window: int = 100, rebuild_seconds: float = 30.0,
          refresh_seconds: float = 5.0, ready: threading.Event | None = None) -> None:
    """Serve until interrupted. ``ready`` is set once the server listens: at once, with a
    page that waits for the database when it does not exist yet."""
    try:
        os.nice(10)
    except OSError:
        pass
    live = LivePage(db, window, rebuild_seconds, refresh_seconds)
    live.rebuild_if_due()
    server = ThreadingHTTPServer((host, port), _handler(live))
    server.daemon_threads = True
    stop = threading.Event()

    def rebuild_loop() -> None:
        while not stop.wait(min(refresh_seconds, rebuild_seconds)):
            try:
                live.rebuild_if_due()
            except Exception as error:  # a damaged read must not stop the server
                print(f"page rebuild failed: {error}", flush=True)

    thread = threading.Thread(target=rebuild_loop, daemon=True)
    thread.start()
    print(f"serving {db} on http://{host}:{server.server_address[1]}/", flush=True)
    if live.data is None:
        print(live.waiting, flush=True)
    if ready is not None:
        ready.set()
    try:
        server.serve_forever()
    finally:
        stop.set()
        server.server_close()
