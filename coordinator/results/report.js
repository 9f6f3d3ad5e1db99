// The report's behaviour: arm toggles, replay animations, and (when served live) polling
// progress.json and replacing the page's fragments from data.json (never a reload).
// Inlined into the page by report_html.py; no library, no network beyond the serving host.
(function () {
  "use strict";
  var NS = "http://www.w3.org/2000/svg";
  var COLOURS = ["#d62728", "#1f77b4", "#ff7f0e", "#9467bd"];
  var TARGETS = ["P", "R1", "R2", "R3"];
  var OFFSETS = [[-7, -7], [7, -7], [-7, 7], [7, 7]];
  var CELL = 32, MARGIN = 8;

  // -- toggles: one checkbox per arm shows or hides its curves and its section -------------
  // (listened to on the document: the live page replaces the checkboxes with its fragments)
  function setShown(key, shown) {
    document.querySelectorAll('.series[data-key="' + CSS.escape(key) + '"]').forEach(
      function (g) { g.style.display = shown ? "" : "none"; });
    document.querySelectorAll('details.variant[data-key="' + CSS.escape(key) + '"]').forEach(
      function (d) { d.classList.toggle("hidden", !shown); });
  }
  function boxes() { return document.querySelectorAll("#toggles input[type=checkbox]"); }
  function applyToggles() {
    boxes().forEach(function (box) { setShown(box.dataset.key, box.checked); });
  }
  document.addEventListener("change", function (event) {
    var box = event.target;
    if (box.matches && box.matches("#toggles input[type=checkbox]")) {
      setShown(box.dataset.key, box.checked);
    }
  });
  document.addEventListener("click", function (event) {
    var id = event.target && event.target.id;
    if (id !== "all-on" && id !== "all-off") { return; }
    boxes().forEach(function (box) { box.checked = id === "all-on"; });
    applyToggles();
  });

  // -- replays --------------------------------------------------------------------------------
  function el(name, attributes, parent) {
    var node = document.createElementNS(NS, name);
    Object.keys(attributes).forEach(function (k) { node.setAttribute(k, attributes[k]); });
    if (parent) { parent.appendChild(node); }
    return node;
  }
  function centre(cell, rover) {
    var x = MARGIN + cell[1] * CELL + CELL / 2, y = MARGIN + cell[0] * CELL + CELL / 2;
    if (rover !== undefined) { x += OFFSETS[rover][0] * 0.8; y += OFFSETS[rover][1] * 0.8; }
    return [x, y];
  }
  function drawFrame(svg, episode, t, caption) {
    while (svg.firstChild) { svg.removeChild(svg.firstChild); }
    var size = 10 * CELL + 2 * MARGIN;
    el("rect", {width: size, height: size, fill: "white"}, svg);
    for (var k = 0; k <= 10; k++) {
      var o = MARGIN + k * CELL;
      el("line", {x1: o, y1: MARGIN, x2: o, y2: MARGIN + 10 * CELL, stroke: "#ccc"}, svg);
      el("line", {x1: MARGIN, y1: o, x2: MARGIN + 10 * CELL, y2: o, stroke: "#ccc"}, svg);
    }
    episode.pois[t].forEach(function (poi, slot) {
      var c = centre(poi);
      el("rect", {x: c[0] - 11, y: c[1] - 11, width: 22, height: 22, fill: "#c7e9c0",
                  stroke: "#2ca02c", "stroke-width": 2, "class": "poi"}, svg);
      el("text", {x: c[0] - 3, y: c[1] + 4, fill: "#2ca02c", "font-size": 10}, svg)
        .textContent = slot;
    });
    if (t >= 1) {
      episode.captures[t - 1].forEach(function (capture) {
        var c = centre(capture[1]);
        el("circle", {cx: c[0], cy: c[1], r: 15, fill: "#ffd700", "fill-opacity": 0.8,
                      stroke: "#b8860b", "class": "capture"}, svg);
      });
    }
    for (var i = 0; i < 4; i++) {
      var trail = [];
      for (var s = Math.max(0, t - 8); s <= t; s++) { trail.push(centre(episode.rovers[s][i], i)); }
      el("polyline", {points: trail.map(function (p) { return p.join(","); }).join(" "),
                      fill: "none", stroke: COLOURS[i], "stroke-width": 2}, svg);
      var here = trail[trail.length - 1];
      if (t < episode.aims.length) {
        var aim = centre(episode.aims[t][i]);
        el("line", {x1: here[0], y1: here[1], x2: aim[0], y2: aim[1], stroke: COLOURS[i],
                    "stroke-dasharray": "3 2"}, svg);
        el("text", {x: here[0] + 6, y: here[1] - 8, fill: COLOURS[i], "font-size": 10},
           svg).textContent = TARGETS[episode.targets[t][i]];
      }
      el("circle", {cx: here[0], cy: here[1], r: 6, fill: COLOURS[i], stroke: "black",
                    "class": "rover"}, svg);
    }
    var sum = 0;
    for (var r = 0; r < t; r++) { sum += episode.rewards[r]; }
    caption.textContent = "step " + t + "/100, captured so far " + sum + ", G = " +
      episode.score;
  }
  function addReplay(container, replay) {
    var box = document.createElement("div");
    box.className = "replay";
    var heading = document.createElement("div");
    heading.textContent = replay.title + (replay.stored_score === null ? "" :
      " (stored score " + replay.stored_score + ")") +
      (replay.database ? ", from " + replay.database : "");
    var size = 10 * CELL + 2 * MARGIN;
    var svg = el("svg", {width: size, height: size, viewBox: "0 0 " + size + " " + size,
                         "class": "replay-svg", "font-family": "sans-serif"});
    var caption = document.createElement("div");
    var play = document.createElement("button");
    var slider = document.createElement("input");
    slider.type = "range"; slider.min = 0; slider.max = 100; slider.value = 0;
    var t = 0, timer = null;
    function show(step) { t = step; slider.value = step; drawFrame(svg, replay.episode, t, caption); }
    function stop() { clearInterval(timer); timer = null; play.textContent = "play"; }
    play.textContent = "play";
    play.addEventListener("click", function () {
      if (timer) { stop(); return; }
      if (t >= 100) { show(0); }
      play.textContent = "pause";
      timer = setInterval(function () { if (t >= 100) { stop(); } else { show(t + 1); } }, 120);
    });
    slider.addEventListener("input", function () { stop(); show(parseInt(slider.value, 10)); });
    [heading, svg, caption, play, slider].forEach(function (n) { box.appendChild(n); });
    container.appendChild(box);
    show(50);  // a frame mid-episode: rovers, trails and targets all visible
  }
  function drawReplays(list) {
    var container = document.getElementById("replays");
    list.forEach(function (replay) { addReplay(container, replay); });
    var note = document.getElementById("replay-note");
    if (note && list.length) { note.parentNode.removeChild(note); }
  }
  drawReplays(JSON.parse(document.getElementById("replay-data").textContent));

  // -- live: progress polling; when the data changed, the fragments are replaced in place ----
  var config = JSON.parse(document.getElementById("page-config").textContent);
  if (!config.live) { return; }
  // the data the table, curves, sections and comparisons show now (page_data.py)
  var shown = JSON.parse(document.getElementById("page-data").textContent);
  var latest = null, fetching = false;
  function cell(text, left) {
    return "<td" + (left ? " class=l" : "") + ">" + String(text).replace(/</g, "&lt;") + "</td>";
  }
  function clock(seconds) {
    var moment = new Date(1000 * seconds);
    return [moment.getHours(), moment.getMinutes(), moment.getSeconds()].map(function (n) {
      return (n < 10 ? "0" : "") + n;
    }).join(":");
  }
  // the table and curves come from one read of the database; say when, and whether the
  // progress above (read at every poll) is newer
  function showAge() {
    var age = document.getElementById("data-age");
    if (!shown.as_of) { age.textContent = ""; return; }
    var same = latest && latest.current && latest.data_version === shown.version;
    age.textContent = "table and curves as of " + clock(shown.as_of) + (same ?
      ": the same data as the progress above" :
      ": the progress above is newer (they are rebuilt at most every " +
      (latest ? latest.rebuild_seconds : "?") + " s while the database changes)");
  }
  function replaceFragments(data) {
    var x = window.scrollX, y = window.scrollY;
    var checked = {}, opened = {};
    boxes().forEach(function (box) { checked[box.dataset.key] = box.checked; });
    document.querySelectorAll(".fragment details[data-key]").forEach(function (d) {
      opened[d.dataset.key] = d.open;
    });
    Object.keys(data.fragments).forEach(function (name) {
      var holder = document.getElementById("fragment-" + name);
      if (holder) { holder.innerHTML = data.fragments[name]; }
    });
    boxes().forEach(function (box) {
      if (Object.prototype.hasOwnProperty.call(checked, box.dataset.key)) {
        box.checked = checked[box.dataset.key];
      }
    });
    document.querySelectorAll(".fragment details[data-key]").forEach(function (d) {
      if (Object.prototype.hasOwnProperty.call(opened, d.dataset.key)) {
        d.open = opened[d.dataset.key];
      }
    });
    applyToggles();
    window.scrollTo(x, y);
    if (!document.querySelector("#replays .replay") && data.replays) {
      drawReplays(data.replays);
    }
    var kept = {};
    Object.keys(data).forEach(function (k) {
      if (k !== "fragments" && k !== "replays") { kept[k] = data[k]; }
    });
    document.getElementById("page-data").textContent = JSON.stringify(kept);
    shown = kept;
  }
  function fetchData() {
    if (fetching) { return; }
    fetching = true;
    fetch("data.json", {cache: "no-store"}).then(function (r) { return r.json(); })
      .then(function (data) {
        fetching = false;
        if (data.version && data.version !== shown.version) { replaceFragments(data); }
        showAge();
      })
      .catch(function (error) {
        fetching = false;
        document.getElementById("data-age").textContent = "data.json unreachable: " + error;
      });
  }
  function show(data) {
    latest = data;
    var waiting = document.getElementById("waiting");
    waiting.textContent = data.waiting || "";
    waiting.style.display = data.waiting ? "" : "none";
    document.getElementById("live-status").textContent = data.summary;
    var procs = "<table><tr><th class=l>process</th><th>pid</th><th>CPU s</th>" +
      "<th>RSS MB</th><th class=l>command</th></tr>" + data.processes.map(function (p) {
        return "<tr>" + cell(p.kind, true) + cell(p.pid) + cell(p.cpu_seconds.toFixed(1)) +
          cell(p.rss_mb.toFixed(0)) + cell(p.command, true) + "</tr>";
      }).join("") + "</table><p>" + data.workers.replace(/</g, "&lt;") + "</p>";
    document.getElementById("live-processes").innerHTML = procs;
    var runs = "<div class=scroll><table id=live-runs-table><tr><th>run</th>" +
      "<th class=l>variant</th><th>seed</th><th class=l>status</th><th>done</th>" +
      "<th>progress</th><th>generations/s</th></tr>" + data.runs.map(function (r) {
        var share = r.generations ? r.generations_done / r.generations : 0;
        return "<tr>" + cell(r.run_id) + cell(r.label || r.variant, true) + cell(r.seed) +
          cell(r.status, true) + cell(r.generations_done + "/" + r.generations) +
          "<td class=l><progress max=1 value=" + share.toFixed(4) + "></progress> " +
          (100 * share).toFixed(1) + " %</td>" + cell(r.rate.toFixed(1)) + "</tr>";
      }).join("") + "</table></div>";
    document.getElementById("live-runs").innerHTML = runs;
    if (data.data_version && data.data_version !== shown.version) { fetchData(); }
    showAge();
  }
  function poll() {
    fetch("progress.json", {cache: "no-store"}).then(function (r) { return r.json(); })
      .then(show)
      .catch(function (error) {
        document.getElementById("live-status").textContent = "server unreachable: " + error;
      });
  }
  // the server puts the progress of the moment into the page, so it shows before any poll
  var initial = JSON.parse(document.getElementById("live-initial").textContent);
  if (initial) { show(initial); }
  setInterval(poll, 1000 * config.refresh);
})();
