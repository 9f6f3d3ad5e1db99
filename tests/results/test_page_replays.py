"""The page's replay in headless Chromium draws what the GIF draws (issue 22), by the same rules
(replay_draw.py): a capture's star for STAR_FRAMES frames with a dashed line to where the POI
respawned, "captured so far" with G on the last frame only, the rovers' numbers in their discs,
the targets' names, and the legend under the replay.

The database is a real run's rows and logging teams (test_replays.write_database), the page is
written by ``bfc-results report`` (typer's CliRunner, in this process) and driven over the
DevTools protocol (test_pages_in_chromium.DevTools). Every one of the 101 frames is compared
with replay_draw's functions. Screenshots at 1400 and 390 px wide go to the test's tmp_path,
and also to $BFC_SCREENSHOTS when that is set (replays-1400.png, replays-390.png).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from bfc.coordinator.results import replay, replay_draw
from bfc.coordinator.results.cli import app as results_app
from bfc.coordinator.store.reads import open_read_only
from tests.results.test_pages_in_chromium import CHROMIUM, DevTools
from tests.results.test_replays import SCORED, write_database

pytestmark = [pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed"),
              pytest.mark.integration, pytest.mark.slow]

#: the page's grid (report.js): 32 px cells inside an 8 px margin
CELL, MARGIN = 32, 8
REPLAY = "document.querySelector('#replays .replay')"
#: what frame t shows, read from the page after moving its slider there
FRAMES = """(function () {
  var box = THE_REPLAY, slider = box.querySelector('input[type=range]'), frames = [];
  for (var t = 0; t <= 100; t++) {
    slider.value = t;
    slider.dispatchEvent(new Event('input'));
    frames.push({
      caption: box.querySelector('.replay-caption').textContent,
      stars: box.querySelectorAll('polygon.capture').length,
      respawns: Array.from(box.querySelectorAll('line.respawn')).map(function (l) {
        return ['x1', 'y1', 'x2', 'y2'].map(function (k) { return +l.getAttribute(k); }); }),
      numbers: Array.from(box.querySelectorAll('text.rover-number')).map(function (n) {
        return [n.textContent, +n.getAttribute('x')]; }),
      discs: Array.from(box.querySelectorAll('circle.rover')).map(function (c) {
        return +c.getAttribute('cx'); }),
      targets: Array.from(box.querySelectorAll('text.target')).map(function (n) {
        return n.textContent; })});
  }
  return frames;
})()""".replace("THE_REPLAY", REPLAY)


def _centre(cell) -> list[float]:
    """A cell's centre on the page, by hand: 8 + 32 column + 16, 8 + 32 row + 16."""
    return [MARGIN + cell[1] * CELL + CELL / 2, MARGIN + cell[0] * CELL + CELL / 2]


def _show_frame(browser: DevTools, t: int) -> None:
    browser.evaluate(f"(function () {{ var s = {REPLAY}.querySelector('input[type=range]'); "
                     f"s.value = {t}; s.dispatchEvent(new Event('input')); }})()")


def _screenshot(browser: DevTools, path: Path, width: int, height: int) -> None:
    browser.send("Emulation.setDeviceMetricsOverride", page=True, width=width, height=height,
                 deviceScaleFactor=1, mobile=width < 600)
    browser.evaluate("Array.from(document.querySelectorAll('h2')).find(function (h) { "
                     "return h.textContent === 'Replays'; }).scrollIntoView()")
    browser.screenshot(path)


def test_the_page_replay_draws_captures_captions_and_rovers_as_the_gif(tmp_path: Path) -> None:
    db = write_database(tmp_path / "page.db", [[0, 10, 20, 30, 33, 39]])
    reader = open_read_only(db)
    try:
        shown = replay.replay_generation(reader, 1, None)  # the default: generation 33, G = 1
    finally:
        reader.close()
    assert shown.label == "generation 33, the best of the last 5 stored" and 33 in SCORED
    episode = shown.episode
    [capture_step] = [t for t, found in enumerate(episode.captures) if found]
    out = tmp_path / "page.html"
    done = CliRunner().invoke(results_app, ["report", "--db", str(db), "--out", str(out)])
    assert done.exit_code == 0, done.output

    browser = DevTools(width=1400, height=1000)
    try:
        browser.send("Page.navigate", page=True, url=out.as_uri())
        assert browser.wait_until(f"{REPLAY} && {REPLAY}.querySelector('circle.rover')", 60)
        heading = browser.evaluate(f"{REPLAY}.firstChild.textContent")
        assert heading.startswith("run 1 (stepwise, seed 5), generation 33, the best of the "
                                  "last 5 stored (stored score 1)")
        legend = browser.evaluate(f"Array.from({REPLAY}.querySelectorAll('.replay-legend div'))"
                                  ".map(function (d) { return d.textContent; })")
        assert legend == list(replay_draw.LEGEND)
        frames = browser.evaluate(FRAMES)
        assert len(frames) == 101
        for t, frame in enumerate(frames):
            # the caption: the GIF's words, G on the last frame only
            assert frame["caption"] == replay_draw.frame_caption(episode, t).replace("   ", ", ")
            assert ("G = " in frame["caption"]) == (t == 100)
            recent = replay_draw.recent_captures(episode, t)
            assert frame["stars"] == len(recent), t
            assert frame["respawns"] == [_centre(cell) + _centre(respawned)
                                         for _, cell, respawned, _ in recent], t
            # each disc carries its rover's number, centred on it
            assert frame["numbers"] == [[str(rover), x] for rover, x in
                                        enumerate(frame["discs"])]
            assert frame["targets"] == ([replay_draw.TARGET_NAMES[k] for k in episode.targets[t]]
                                        if t < 100 else [])
        # by hand: the one capture (at the end of step capture_step) shows from the next frame
        # for 6 frames, its dashed line from the captured cell to where its slot respawned
        after = capture_step + 1
        assert [frames[t]["stars"] for t in range(after - 1, after + 7)] == [0] + [1] * 6 + [0]
        [(slot, cell)] = episode.captures[capture_step]
        assert episode.pois[after][slot] != cell  # the slot moved
        assert frames[after]["respawns"] == [_centre(cell) + _centre(episode.pois[after][slot])]
        assert frames[after]["caption"] == f"step {after}/100, captured so far 1"
        assert frames[99]["caption"] == "step 99/100, captured so far 1"
        assert frames[100]["caption"] == "step 100/100, captured so far 1, G = 1"

        _show_frame(browser, after)
        _screenshot(browser, tmp_path / "replays-1400.png", 1400, 1000)
        _screenshot(browser, tmp_path / "replays-390.png", 390, 844)
        fits = browser.evaluate(f"JSON.stringify({REPLAY}.getBoundingClientRect())")
        assert json.loads(fits)["right"] <= 390  # the replay fits a phone's width
        assert not browser.errors(), browser.errors()
    finally:
        browser.close()
