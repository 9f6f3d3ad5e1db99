"""Does the live page slow a sweep? One sweep, alternating windows with and without the page.

    python -m bench.live_page --out live-page.json [--window 45] [--pairs 3]

Starts a sweep (``bfc-coordinator start``), and ``bfc-results serve`` on its database. Then,
for ``pairs`` times: a window with no browser, and a window with headless Chromium holding the
live page open (it polls progress.json every 5 s, and the server rebuilds the page when rows
land, at most every 30 s), plus one more client fetching the page and progress.json every 5 s.
Each window's rate is the growth of ``sum(runs.generations_done)`` over it, read from the
database read-only. Alternating windows of the same sweep share the machine's other load.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path


def _done(db: Path) -> int:
    connection = sqlite3.connect(f"{db.resolve().as_uri()}?mode=ro", uri=True)
    try:
        return int(connection.execute(
            "select coalesce(sum(generations_done), 0) from runs").fetchone()[0])
    finally:
        connection.close()


def _poller(url: str, stop: threading.Event) -> None:
    while not stop.wait(5.0):
        for path in ("", "progress.json"):
            try:
                urllib.request.urlopen(url + path, timeout=10).read()
            except OSError:
                pass


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--window", type=float, default=45.0)
    parser.add_argument("--pairs", type=int, default=3)
    parser.add_argument("--variant", default="all")
    parser.add_argument("--generations", type=int, default=2000)
    parser.add_argument("--port", type=int, default=8799)
    parser.add_argument("--listen", default="tcp/127.0.0.1:7699")
    arguments = parser.parse_args()
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        sys.exit("chromium is not installed")
    folder = Path(tempfile.mkdtemp(prefix="bfc-live-page-"))
    db = folder / "sweep.db"
    bin_dir = Path(sys.executable).parent
    coordinator = subprocess.Popen(
        [str(bin_dir / "bfc-coordinator"), "start", "--variant", arguments.variant,
         "--generations", str(arguments.generations), "--db", str(db), "--listen",
         arguments.listen, "--quiet"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    while not db.exists() or _done(db) == 0:  # start-up and kernel loading are not measured
        time.sleep(1.0)
    server = subprocess.Popen(
        [str(bin_dir / "bfc-results"), "serve", "--db", str(db), "--port", str(arguments.port)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{arguments.port}/"
    windows = []
    try:
        time.sleep(5.0)
        for pair in range(arguments.pairs):
            for page_open in (False, True):
                browser, stop, poller = None, threading.Event(), None
                if page_open:
                    browser = subprocess.Popen(
                        [chromium, "--headless", "--no-sandbox", "--disable-gpu",
                         "--remote-debugging-port=0", f"--user-data-dir={folder / 'profile'}",
                         url], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                    poller = threading.Thread(target=_poller, args=(url, stop), daemon=True)
                    poller.start()
                started, before = time.monotonic(), _done(db)
                time.sleep(arguments.window)
                elapsed, after = time.monotonic() - started, _done(db)
                if browser is not None:
                    stop.set()
                    browser.terminate()
                    browser.wait(timeout=20)
                windows.append({"pair": pair, "page_open": page_open, "seconds": elapsed,
                                "generations": after - before,
                                "rate": (after - before) / elapsed})
                print(json.dumps(windows[-1]), flush=True)
                if coordinator.poll() is not None:
                    raise SystemExit("the sweep ended before the last window; use more "
                                     "--generations")
    finally:
        server.terminate()
        coordinator.terminate()
        coordinator.wait(timeout=60)
    closed = [w["rate"] for w in windows if not w["page_open"]]
    opened = [w["rate"] for w in windows if w["page_open"]]
    summary = {"windows": windows, "rate_without_page": sum(closed) / len(closed),
               "rate_with_page": sum(opened) / len(opened),
               "ratio": (sum(opened) / len(opened)) / (sum(closed) / len(closed))}
    arguments.out.write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps({k: v for k, v in summary.items() if k != "windows"}))


if __name__ == "__main__":
    main()
