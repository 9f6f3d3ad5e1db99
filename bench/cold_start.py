"""A new user's first run, timed: from a fresh clone, a fresh venv and an empty numba cache,
the README's main command, from its start to the first generation row and to its exit.

    python -m bench.cold_start --refs main,compile --rounds 2     # alternating, 4 runs

Each run: ``git clone`` of this repository at REF into a temporary folder, ``python3 -m venv``
and ``pip install -e .`` there (not timed), then ``bfc-coordinator start --variant
bidi_ens_td_lambda`` on a free port (``--generations`` to shorten it) in an empty folder, with
``XDG_CACHE_HOME`` pointing at an empty folder (so bfc's default numba cache folder is cold)
and ``NUMBA_CACHE_DIR`` unset. A poller reads ``results.db`` every 0.1 s for the first row
of ``generations``. Printed per run: seconds to the first row, to the exit, the command's CPU
seconds (its own and its children's) and the machine's load average at the start.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import socket
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from bench.machine import REPO


def _first_row(db: Path, stop: threading.Event, started: float, found: list[float]) -> None:
    while not stop.is_set():
        if db.exists():
            try:
                with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=0.05) as link:
                    if link.execute("SELECT 1 FROM generations LIMIT 1").fetchone():
                        found.append(time.monotonic() - started)
                        return
            except sqlite3.Error:
                pass
        time.sleep(0.1)


def one_run(ref: str, generations: int | None, keep: bool = False) -> dict[str, object]:
    folder = Path(tempfile.mkdtemp(prefix=f"bfc-cold-{ref.replace('/', '-')}-"))
    try:
        clone = folder / "clone"
        subprocess.run(["git", "clone", "-q", "--branch", ref, str(REPO), str(clone)],
                       check=True)
        subprocess.run([sys.executable, "-m", "venv", str(clone / ".venv")], check=True)
        subprocess.run([str(clone / ".venv" / "bin" / "pip"), "install", "-q", "-e", "."],
                       cwd=clone, check=True, capture_output=True)
        work, cache = folder / "work", folder / "xdg-cache"
        work.mkdir()
        cache.mkdir()
        environment = {key: value for key, value in os.environ.items()
                       if key not in ("NUMBA_CACHE_DIR", "VIRTUAL_ENV", "PYTHONPATH")}
        environment["XDG_CACHE_HOME"] = str(cache)
        # A free port: another coordinator on this machine may hold the default 7447.
        with socket.socket() as probe:
            probe.bind(("127.0.0.1", 0))
            port = probe.getsockname()[1]
        command = [str(clone / ".venv" / "bin" / "bfc-coordinator"), "start",
                   "--variant", "bidi_ens_td_lambda", "--listen", f"tcp/127.0.0.1:{port}"]
        if generations is not None:
            command += ["--generations", str(generations)]
        load = os.getloadavg()[0]
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        stop, found = threading.Event(), []
        started = time.monotonic()
        poller = threading.Thread(target=_first_row,
                                  args=(work / "results.db", stop, started, found))
        poller.start()
        done = subprocess.run(command, cwd=work, env=environment, capture_output=True,
                              text=True, stdin=subprocess.DEVNULL)
        total = time.monotonic() - started
        stop.set()
        poller.join()
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        said = [line for line in done.stderr.splitlines()
                if line.startswith(("kernels ready", "first generation"))]
        commit = subprocess.run(["git", "-C", str(clone), "rev-parse", "--short", "HEAD"],
                                capture_output=True, text=True).stdout.strip()
        return {"ref": ref, "commit": commit, "exit": done.returncode,
                "first_row_s": found[0] if found else None, "total_s": total,
                "cpu_s": cpu, "load_at_start": load, "said": said,
                "stderr_tail": done.stderr.splitlines()[-3:] if done.returncode else []}
    finally:
        if not keep:
            shutil.rmtree(folder, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.cold_start", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--refs", default="main", help="comma-separated branches, alternated")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--generations", type=int, help="default: the README's (6000)")
    parser.add_argument("--json", type=Path, help="also write the runs here")
    args = parser.parse_args(argv)
    runs = []
    print("| ref | commit | first row s | exit s | CPU s | load at start | exit code |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for _ in range(args.rounds):
        for ref in args.refs.split(","):
            run = one_run(ref, args.generations)
            runs.append(run)
            first = "-" if run["first_row_s"] is None else f"{run['first_row_s']:.1f}"
            print(f"| {ref} | {run['commit']} | {first} | {run['total_s']:.1f} | "
                  f"{run['cpu_s']:.1f} | {run['load_at_start']:.1f} | {run['exit']} |",
                  flush=True)
    if args.json:
        args.json.write_text(json.dumps(runs, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
