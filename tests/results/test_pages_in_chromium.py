"""The report and the live page in a real browser: headless Chromium (Debian's ``chromium``;
.ci/run installs it) loads each, runs its script, and we check that the table, the curves and a
replay rendered, that the console logged no error, and keep a screenshot.

The live page's update in place is driven over the DevTools protocol (:class:`DevTools`, on
Chromium's --remote-debugging-pipe): a variant toggled off, a section opened and the page
scrolled, then new rows in the database; the toggle, the section and the scroll position must
survive the update, and the table must show the new numbers, with no reload.

Screenshots go to the test's tmp_path, and also to $BFC_SCREENSHOTS when that is set.

The sweep is computed by ``bfc-coordinator start`` and the report written by ``bfc-results
report``, both in this process (typer's CliRunner on their apps); the pages are then loaded by
Chromium and served, for the live page, by a real ``bfc-results serve``.
"""

from __future__ import annotations

import base64
import fcntl
import json
import os
import re
import select
import shutil
import subprocess
import sys
import time
import urllib.request
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from bfc.coordinator.results.cli import app as results_app
from bfc.coordinator.results.table import format_interval
from bfc.coordinator.run_records import GenerationRecord
from bfc.coordinator.store.results_store import ResultsStore, open_database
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


def _keep(screenshot: Path) -> None:
    keep = os.environ.get("BFC_SCREENSHOTS")
    if keep:
        Path(keep).mkdir(parents=True, exist_ok=True)
        shutil.copy(screenshot, Path(keep) / screenshot.name)


class DevTools:
    """One headless Chromium page driven over the DevTools protocol on a pipe
    (--remote-debugging-pipe: Chromium reads requests on fd 3 and writes answers on fd 4, each
    a JSON message ended by a NUL byte). Events met while waiting for an answer are kept in
    ``events`` (the page's uncaught exceptions and console errors among them)."""

    def __init__(self, width: int = 1400, height: int = 2000, mobile: bool = False) -> None:
        requests_read, self._requests = os.pipe()
        self._answers, answers_write = os.pipe()

        def wire() -> None:  # in the child, before exec: the pipe ends become fds 3 and 4
            high = [fcntl.fcntl(fd, fcntl.F_DUPFD, 10) for fd in (requests_read, answers_write)]
            os.dup2(high[0], 3)
            os.dup2(high[1], 4)

        self.process = subprocess.Popen(
            [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
             "--remote-debugging-pipe", f"--window-size={width},{height}", "about:blank"],
            preexec_fn=wire, close_fds=False, stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        os.close(requests_read)
        os.close(answers_write)
        self._buffer, self._count, self.events = b"", 0, []
        target = self.send("Target.createTarget", url="about:blank")["targetId"]
        self.session = self.send("Target.attachToTarget", targetId=target,
                                 flatten=True)["sessionId"]
        self.width, self.mobile = width, mobile
        self.send("Emulation.setDeviceMetricsOverride", page=True, width=width, height=height,
                  deviceScaleFactor=1, mobile=mobile)
        self.send("Runtime.enable", page=True)
        self.send("Page.enable", page=True)

    def send(self, method: str, page: bool = False, timeout: float = 60, **params: Any) -> Any:
        """The result of one request (``page``: to the page's session, else to the browser)."""
        self._count += 1
        message: dict[str, Any] = {"id": self._count, "method": method, "params": params}
        if page:
            message["sessionId"] = self.session
        os.write(self._requests, json.dumps(message).encode() + b"\0")
        until = time.monotonic() + timeout
        while True:
            while b"\0" not in self._buffer:
                left = until - time.monotonic()
                ready, _, _ = select.select([self._answers], [], [], max(left, 0))
                assert ready, f"Chromium did not answer {method} in {timeout} s"
                chunk = os.read(self._answers, 1 << 20)
                assert chunk, "Chromium closed its DevTools pipe"
                self._buffer += chunk
            text, self._buffer = self._buffer.split(b"\0", 1)
            answer = json.loads(text)
            if answer.get("id") == self._count:
                assert "error" not in answer, (method, answer["error"])
                return answer["result"]
            self.events.append(answer)

    def evaluate(self, expression: str) -> Any:
        """The value of a JavaScript expression in the page (promises awaited)."""
        result = self.send("Runtime.evaluate", page=True, expression=expression,
                           returnByValue=True, awaitPromise=True)
        assert "exceptionDetails" not in result, result["exceptionDetails"]
        return result["result"].get("value")

    def wait_until(self, expression: str, timeout: float) -> bool:
        """Whether ``expression`` became true within ``timeout`` seconds (an expression that
        throws, as on the page before the one navigated to, counts as false)."""
        guarded = f"(function () {{ try {{ return !!({expression}); }} catch (e) {{ " \
                  "return false; } })()"
        until = time.monotonic() + timeout
        while time.monotonic() < until:
            if self.evaluate(guarded):
                return True
            time.sleep(0.2)
        return False

    def screenshot(self, path: Path) -> None:
        data = self.send("Page.captureScreenshot", page=True, format="png")["data"]
        path.write_bytes(base64.b64decode(data))
        assert path.stat().st_size > 20_000
        _keep(path)

    def full_page_screenshot(self, path: Path) -> None:
        """The whole page, top to bottom, at the page's width (the view is made as tall as
        the page for the shot, then put back)."""
        height = self.evaluate("document.documentElement.scrollHeight")
        view = self.evaluate("window.innerHeight")
        self.send("Emulation.setDeviceMetricsOverride", page=True, width=self.width,
                  height=height, deviceScaleFactor=1, mobile=self.mobile)
        self.screenshot(path)
        self.send("Emulation.setDeviceMetricsOverride", page=True, width=self.width,
                  height=view, deviceScaleFactor=1, mobile=self.mobile)

    def errors(self) -> list[str]:
        found = []
        for event in self.events:
            params = event.get("params", {})
            if event.get("method") == "Runtime.exceptionThrown":
                found.append(json.dumps(params["exceptionDetails"])[:500])
            elif (event.get("method") == "Runtime.consoleAPICalled"
                  and params.get("type") == "error"):
                found.append(json.dumps(params.get("args"))[:500])
        return found

    def close(self) -> None:
        os.close(self._requests)  # Chromium quits when its pipe closes
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(timeout=10)
        os.close(self._answers)


#: the table's (label, converged cell) pairs, as the page shows them
TABLE_CELLS = ("Array.from(document.querySelectorAll('#results-table tr[data-label]'))"
               ".map(function (tr) { return [tr.dataset.label, "
               "tr.querySelector('td.converged').textContent]; })")
STATE = """(function () {
  var box = document.querySelector('#toggles input[data-key="stepwise"]');
  var series = document.querySelectorAll('#curves .series[data-key="stepwise"]');
  return {checked: box.checked,
          series_hidden: Array.from(series).every(function (g) {
            return g.style.display === "none"; }) && series.length > 0,
          section_hidden: document.querySelector('details.variant[data-key="stepwise"]')
            .classList.contains("hidden"),
          other_open: document.querySelector('details.variant[data-key="no_critic"]').open,
          scroll: window.scrollY, marker: window.notReloaded === true,
          version: JSON.parse(document.getElementById("page-data").textContent).version,
          age: document.getElementById("data-age").textContent};
})()"""


def _expected_cells(db: Path) -> list[list[str]]:
    done = subprocess.run([*RESULTS, "table", "--db", str(db), "--json", "--include-unfinished"],
                          capture_output=True, text=True, timeout=120, env=environment())
    assert done.returncode == 0, done.stderr
    return [[row["label"], format_interval(row["converged_mean"], row["converged_ci95"])]
            for row in json.loads(done.stdout)]


def _serve(db: Path, port: int) -> subprocess.Popen:
    """A real ``bfc-results serve`` of ``db``, polled every 0.5 s, rebuilt at most every 1 s."""
    return subprocess.Popen([*RESULTS, "serve", "--db", str(db), "--port", str(port),
                             "--refresh-seconds", "0.5", "--rebuild-seconds", "1"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            env=environment(), text=True)


def test_the_live_page_updates_in_place_and_keeps_what_the_user_did(
        database: Path, tmp_path: Path) -> None:
    db = tmp_path / "live.db"
    for suffix in ("", "-wal"):  # a copy: the module's sweep stays as the other tests expect
        if Path(f"{database}{suffix}").exists():
            shutil.copy(f"{database}{suffix}", f"{db}{suffix}")
    port = free_port()
    server = _serve(db, port)
    browser = None
    try:
        url = f"http://127.0.0.1:{port}/"
        assert wait_for(lambda: _answers(url), 120, interval=0.1), "the server never answered"
        browser = DevTools()
        browser.send("Page.navigate", page=True, url=url)
        assert browser.wait_until("document.readyState === 'complete' && "
                                  "!!document.querySelector('#toggles input')", 60)
        before_cells = browser.evaluate(TABLE_CELLS)
        assert before_cells == _expected_cells(db)
        # what a user does: stepwise off, no_critic's section opened, the page scrolled
        browser.evaluate("""(function () {
          document.querySelector('#toggles input[data-key="stepwise"]').click();
          document.querySelector('details.variant[data-key="no_critic"] summary').click();
          window.notReloaded = true; })()""")
        assert browser.wait_until("document.getElementById('data-age').textContent"
                                  ".indexOf('same data') >= 0", 20)
        browser.screenshot(tmp_path / "livepage-before.png")
        browser.evaluate("window.scrollTo(0, 150)")
        before = browser.evaluate(STATE)
        assert before["checked"] is False and before["series_hidden"] and before["other_open"]
        assert before["section_hidden"] and before["scroll"] == 150
        assert str(tmp_path) not in browser.evaluate("document.documentElement.outerHTML")

        # the data change: every stepwise run gains a generation of score 50
        writer = open_database(db)
        store = ResultsStore(writer, "etest")
        for run in (1, 2):
            store.add_generation(run, GenerationRecord(120, 50.0, None, 0.0, 0.0, 0.0, 0.0,
                                                       None, None, 0.0), 121)
        store.flush()
        writer.close()
        expected = _expected_cells(db)
        assert expected != before_cells
        # (a rebuild waits 10 x the last one's time: the first, with its replays, is slow)
        assert wait_for(lambda: browser.evaluate(TABLE_CELLS) == expected, 120,
                        interval=0.5), (browser.evaluate(TABLE_CELLS), expected)
        after = browser.evaluate(STATE)
        assert after["version"] != before["version"]
        assert after["marker"], "the page was reloaded"
        assert after["checked"] is False and after["series_hidden"] and after["section_hidden"]
        assert after["other_open"] and after["scroll"] == 150
        assert "table and curves as of" in after["age"]
        browser.evaluate("window.scrollTo(0, 0)")
        browser.screenshot(tmp_path / "livepage-after.png")
        assert str(tmp_path) not in browser.evaluate("document.documentElement.outerHTML")
        assert not browser.errors(), browser.errors()
    finally:
        if browser is not None:
            browser.close()
        server.terminate()
        server.wait(timeout=10)


def test_the_waiting_page_turns_into_the_report(database: Path, tmp_path: Path) -> None:
    db = tmp_path / "later.db"
    port = free_port()
    server = _serve(db, port)
    browser = None
    try:
        url = f"http://127.0.0.1:{port}/"
        assert wait_for(lambda: _answers(url), 120, interval=0.1), "the server never answered"
        browser = DevTools()
        browser.send("Page.navigate", page=True, url=url)
        waiting = ("waiting for later.db: start the sweep with bfc-coordinator start --db "
                   "later.db")
        assert browser.wait_until(f"document.getElementById('waiting').textContent === "
                                  f"{json.dumps(waiting)}", 60)
        assert browser.evaluate("document.querySelectorAll('#results-table').length") == 0
        browser.evaluate("window.notReloaded = true")
        copy = tmp_path / "copying.db"
        shutil.copy(database, copy)
        os.replace(copy, db)  # the database appears, with its runs
        assert browser.wait_until("document.querySelectorAll('#results-table tr[data-label]')"
                                  ".length === 2", 60)
        # (the waiting line goes with the next progress poll, which may come just after)
        assert browser.wait_until("document.getElementById('waiting').style.display === "
                                  "'none'", 10)
        assert browser.evaluate("window.notReloaded === true"), "the page was reloaded"
        assert browser.evaluate(TABLE_CELLS) == _expected_cells(db)
        assert browser.wait_until("document.querySelectorAll('#replays .rover').length === 8",
                                  10)  # the replays too, drawn from data.json
        assert not browser.errors(), browser.errors()
    finally:
        if browser is not None:
            browser.close()
        server.terminate()
        server.wait(timeout=10)


#: the boxes of the page's parts that issue 22 is about, as the browser lays them out
#: (getBoundingClientRect, CSS pixels; each converged cell scrolled beside its arm's label,
#: each chart scrolled to its far right, every section opened)
BOXES = """(function () {
  function box(element) {
    var r = element.getBoundingClientRect();
    return {left: r.left, right: r.right, top: r.top, bottom: r.bottom, width: r.width,
            height: r.height};
  }
  function scroller(element) {  // the nearest box that scrolls it sideways, or null
    for (var up = element.parentElement; up; up = up.parentElement) {
      if (up.scrollWidth > up.clientWidth && getComputedStyle(up).overflowX === "auto") {
        return up;
      }
    }
    return null;
  }
  function scrolledRight(element) {  // its scrolling box, if any, at its far right
    var up = scroller(element);
    if (up) { up.scrollLeft = up.scrollWidth; }
    return !!up;
  }
  function scrolledBeside(element, fixed) {  // its box scrolled to put it just right of fixed
    var up = scroller(element);
    if (up) {
      up.scrollLeft += element.getBoundingClientRect().left - fixed.getBoundingClientRect().right;
    }
  }
  var out = {view: window.innerWidth, page_width: document.documentElement.scrollWidth,
             converged: [], labels_beside: [], charts: [], end_labels: [], configs: []};
  var curves = document.getElementById("curves");
  out.curves = curves ? box(curves) : null;
  out.curves_scrolls = curves ? scrolledRight(curves) : false;
  document.querySelectorAll("#curves .end-label text").forEach(function (t) {
    out.end_labels.push(Object.assign(box(t), {text: t.textContent}));
  });
  document.querySelectorAll("#results-table td.converged").forEach(function (td) {
    var label = td.parentElement.firstElementChild;  // the arm's label: it stays in view
    scrolledBeside(td, label);
    out.converged.push(box(td));
    out.labels_beside.push(box(label));
  });
  document.querySelectorAll("details").forEach(function (d) { d.open = true; });
  document.querySelectorAll("svg.chart").forEach(function (svg) {
    var up = scroller(svg);
    if (up) { up.scrollLeft = 0; }
    var left = svg.getBoundingClientRect().left;  // its box scrolled to its far left
    scrolledRight(svg);
    // the words' size on screen: their font size times the chart's scale
    var scale = svg.getBoundingClientRect().width / svg.viewBox.baseVal.width;
    var sizes = Array.from(svg.querySelectorAll("text")).map(function (t) {
      return parseFloat(getComputedStyle(t).fontSize) * scale; });
    out.charts.push(Object.assign(box(svg), {smallest_text: Math.min.apply(null, sizes),
                                            left_before: left,
                                            holder: box(svg.parentElement)}));
  });
  document.querySelectorAll(".arm-config").forEach(function (c) { out.configs.push(box(c)); });
  out.page_width_after = document.documentElement.scrollWidth;
  return out;
})()"""


def _pages(database: Path, folder: Path) -> dict[str, Path]:
    """The report of the module's sweep, of arms with long labels and settings off the
    defaults, and of one run (test_report_page.py's hand-made databases)."""
    from tests.results.test_report_page import make_arms_database

    pages = {}
    for name, make in (("sweep", None), ("arms", make_arms_database),
                       ("one-run", lambda path: make_arms_database(path, single=True))):
        db = database if make is None else folder / f"{name}.db"
        if make is not None:
            make(db)
        pages[name] = folder / f"page-{name}.html"
        done = CliRunner().invoke(results_app, ["report", "--db", str(db), "--out",
                                                str(pages[name])])
        assert done.exit_code == 0, done.output
    return pages


def _within(inner: dict[str, float], left: float, right: float) -> bool:
    return inner["left"] >= left - 0.5 and inner["right"] <= right + 0.5


def test_the_page_at_390_and_1400_pixels(database: Path, tmp_path: Path) -> None:
    """Issue 22, measured on the laid-out page (element boxes, not pixels): at 390 px (a phone,
    the viewport tag obeyed) the page itself never scrolls sideways, the table's converged
    column and every chart are reachable in their own scrolling boxes, with the arm's label
    kept beside the converged score and the charts' words at 7 px or more; at 1400 px nothing
    scrolls and the main chart shows its end labels whole. Screenshots: page-390.png and
    page-1400.png (the sweep), page-arms-*.png and page-one-run-*.png."""
    pages = _pages(database, tmp_path)
    for width in (390, 1400):
        browser = DevTools(width=width, height=900, mobile=width < 800)
        try:
            for name, page in pages.items():
                browser.send("Page.navigate", page=True, url=page.as_uri())
                assert browser.wait_until("document.readyState === 'complete'", 60)
                shot = f"page-{width}.png" if name == "sweep" else f"page-{name}-{width}.png"
                browser.full_page_screenshot(tmp_path / shot)
                boxes = browser.evaluate(BOXES)
                view, where = boxes["view"], f"{name} at {width} px"
                assert view == width, where
                assert boxes["page_width"] <= view and boxes["page_width_after"] <= view, where
                assert boxes["converged"] and boxes["charts"], where
                # a line is named at its end when there are several (svg.line_chart)
                assert bool(boxes["end_labels"]) == (name != "one-run"), where
                for cell, label in zip(boxes["converged"], boxes["labels_beside"], strict=True):
                    assert _within(cell, 0, view), (where, cell)
                    assert _within(label, 0, cell["left"] + 1.0), (where, label, cell)
                for chart in boxes["charts"]:
                    assert _within(chart["holder"], 0, view), (where, chart)
                    holder = chart["holder"]  # its left edge, then its right edge in view:
                    assert chart["left_before"] >= holder["left"] - 0.5, (where, chart)
                    assert chart["right"] <= holder["right"] + 0.5, (where, chart)
                    assert chart["smallest_text"] >= 7.0, (where, chart)
                for block in boxes["configs"]:
                    assert _within(block, 0, view), (where, block)
                if width == 1400:
                    assert not boxes["curves_scrolls"], where
                    for label in boxes["end_labels"]:
                        assert _within(label, boxes["curves"]["left"],
                                       boxes["curves"]["right"]), (where, label)
                        assert label["right"] <= view, (where, label)
                    assert all(cell["right"] <= view for cell in boxes["converged"]), where
            assert not browser.errors(), browser.errors()
        finally:
            browser.close()
