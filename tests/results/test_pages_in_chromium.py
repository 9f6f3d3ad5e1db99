"""The report and the live page in a real browser: headless Chromium (Debian's ``chromium``;
.ci/run installs it) loads each, runs its script, and we check that the table, the curves and a
replay rendered, that the console logged no error, and keep a screenshot.

Screenshots go to the test's tmp_path, and also to $BFC_SCREENSHOTS when that is set.

The sweep is computed by ``bfc-coordinator start`` and the report written by ``bfc-results
report``, both in this process (typer's CliRunner on their apps); the pages are then loaded by
Chromium and served, for the live page, by a real ``bfc-results serve``.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import urllib.request
from pathlib import Path

import pytest
from typer.testing import CliRunner

from bfc.coordinator.results.cli import app as results_app
from tests.support.processes import environment, free_port, start_in_process, wait_for

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = [pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed"),
              pytest.mark.integration, pytest.mark.slow]
RESULTS = [sys.executable, "-m", "bfc.coordinator.results.cli"]


def browse(url: str, *, screenshot: Path | None = None, wait_ms: int = 3000) -> tuple[str, str]:
    """(the DOM after the page's scripts ran, Chromium's log) of ``url``, and its screenshot
    if asked for, from one Chromium run.

    A file page runs on virtual time (its scripts finish at once); the live page polls
    forever and fetches from the server, which stalls virtual time, so it gets ``wait_ms``
    of real time instead (--timeout)."""
    wait = (f"--virtual-time-budget={wait_ms}" if url.startswith("file:")
            else f"--timeout={wait_ms}")
    command = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
               "--enable-logging=stderr", "--v=0", wait, "--window-size=1400,2000",
               "--dump-dom", *([f"--screenshot={screenshot}"] if screenshot else []), url]
    dom = subprocess.run(command, capture_output=True, text=True, timeout=180)
    if screenshot is not None:
        assert dom.returncode == 0, dom.stderr[-2000:]
        assert screenshot.stat().st_size > 20_000
        keep = os.environ.get("BFC_SCREENSHOTS")
        if keep:
            Path(keep).mkdir(parents=True, exist_ok=True)
            shutil.copy(screenshot, Path(keep) / screenshot.name)
    return dom.stdout, dom.stderr


def console_errors(log: str) -> list[str]:
    return [line for line in log.splitlines()
            if re.search(r"Uncaught|CONSOLE.*(error|Error)", line)]


@pytest.fixture(scope="module")
def database(tmp_path_factory) -> Path:
    """A real sweep: two variants (one with a critic) of two seeds, 120 generations."""
    db = tmp_path_factory.mktemp("sweep") / "results.db"
    arguments = ("--variant", "stepwise,no_critic", "--runs", "2", "--generations", "120",
                 "--evaluation-episodes", "5", "--workers", "1")
    argv = sys.argv
    sys.argv = ["bfc-coordinator", "start", "--db", str(db), *arguments]  # the stored command
    try:
        code, stderr = start_in_process(db, *arguments)
    finally:
        sys.argv = argv
    assert code == 0, stderr
    return db


def check_rendered(dom: str) -> None:
    assert 'id="results-table"' in dom and dom.count("<tr data-variant=") == 2
    assert 'id="curves"' in dom and dom.count('class="series"') >= 2
    assert dom.count('<input type="checkbox" checked="" data-key=') == 2  # a toggle a variant
    assert "critic F against G" in dom and "squared critic error" in dom
    assert 'id="comparisons"' in dom
    # the replays are drawn by the page's script: rovers exist only if it ran
    assert dom.count('class="replay-svg"') == 2 and dom.count('class="rover"') == 8
    assert "--variant stepwise,no_critic" in dom  # the experiment's command


def test_the_console_check_sees_an_uncaught_error(tmp_path: Path) -> None:
    page = tmp_path / "broken.html"
    page.write_text("<html><body><script>throw new Error('deliberate')</script></body></html>")
    _, log = browse(page.as_uri(), wait_ms=500)
    assert console_errors(log), log[-2000:]


def test_the_report_renders_from_disk_with_no_network(database: Path, tmp_path: Path) -> None:
    out = tmp_path / "report.html"
    done = CliRunner().invoke(results_app, ["report", "--db", str(database), "--out", str(out)])
    assert done.exit_code == 0, done.output
    html = out.read_text()
    assert not re.search(r"<(script|link|img)[^>]+(src|href)=", html)  # everything inline
    # the SVG namespace is a name, not a fetch
    assert "http://" not in html.replace("http://www.w3.org/2000/svg", "")
    assert "https://" not in html
    dom, log = browse(out.as_uri(), screenshot=tmp_path / "report.png")
    check_rendered(dom)
    assert not console_errors(log), console_errors(log)


def test_the_live_page_renders_and_polls_progress(database: Path, tmp_path: Path) -> None:
    port = free_port()
    server = subprocess.Popen([*RESULTS, "serve", "--db", str(database), "--port", str(port),
                               "--refresh-seconds", "1"], stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, env=environment(), text=True)
    try:
        url = f"http://127.0.0.1:{port}/"
        assert wait_for(lambda: _answers(url), 120, interval=0.1), "the server never answered"
        dom, log = browse(url, screenshot=tmp_path / "live.png", wait_ms=8000)
        check_rendered(dom)
        status = re.search(r'id="live-status">([^<]*)', dom)
        assert 'id="live-runs-table"' in dom, status and status.group(1)
        assert dom.count('<progress max="1"') == 4
        assert "480 of 480 generations" in dom
        assert not console_errors(log), console_errors(log)
        with urllib.request.urlopen(url + "progress.json", timeout=5) as answer:
            assert b'"runs"' in answer.read()
    finally:
        server.terminate()
        server.wait(timeout=10)


def _answers(url: str) -> bool:
    try:
        urllib.request.urlopen(url, timeout=2).read()
    except OSError:
        return False
    return True
