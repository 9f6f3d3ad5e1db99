// The report's behaviour: arm toggles, replay animations, and (when served live) polling
// progress.json and replacing the page's fragments from data.json (never a reload).
// Inlined into the page by report_html.py; no library, no network beyond the serving host.
(function () {
  "use strict";
  var NS = "http://www.w3.org/2000/svg";
  var COLOURS = ["#d62728", "#1f77b4", "#ff7f0e", "#9467bd"];
  var POI_COLOUR = "#2ca02c";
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

  // -- replays: drawn by replay_draw.py's rules (its GIF), with the names, the legend and the
  // star's frames it passes in each replay's "drawing" (replay.py) --------------------------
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
  function star(x, y, r) {  // a five-pointed star, as replay_draw._star
    var points = [];
    for (var k = 0; k < 10; k++) {
      var radius = k % 2 === 0 ? r : r * 0.45, angle = -Math.PI / 2 + k * Math.PI / 5;
      points.push((x + radius * Math.cos(angle)).toFixed(1) + "," +
                  (y + radius * Math.sin(angle)).toFixed(1));
    }
    return points.join(" ");
  }
  // [slot, captured cell, the cell the slot respawned at, age in frames] of the captures at
  // the end of steps t - frames .. t - 1, newest last (replay_draw.recent_captures)
  function recentCaptures(episode, t, frames) {
    var found = [];
    for (var step = Math.max(0, t - frames); step < t; step++) {
      episode.captures[step].forEach(function (capture) {
        found.push([capture[0], capture[1], episode.pois[step + 1][capture[0]], t - 1 - step]);
      });
    }
    return found;
  }
  // "step t/100, captured so far n", and the episode's G on the last frame only
  // (replay_draw.frame_caption)
  function frameCaption(episode, t) {
    var steps = episode.rewards.length, sum = 0;
    for (var r = 0; r < t; r++) { sum += episode.rewards[r]; }
    return "step " + t + "/" + steps + ", captured so far " + sum +
      (t >= steps ? ", G = " + episode.score : "");
  }
  function drawFrame(svg, episode, drawing, t, caption) {
    while (svg.firstChild) { svg.removeChild(svg.firstChild); }
    var size = 10 * CELL + 2 * MARGIN, names = drawing.target_names || [];
    el("rect", {width: size, height: size, fill: "white"}, svg);
    for (var k = 0; k <= 10; k++) {
      var o = MARGIN + k * CELL;
      el("line", {x1: o, y1: MARGIN, x2: o, y2: MARGIN + 10 * CELL, stroke: "#ccc"}, svg);
      el("line", {x1: MARGIN, y1: o, x2: MARGIN + 10 * CELL, y2: o, stroke: "#ccc"}, svg);
    }
    // a capture: a star on the captured cell, shrinking with its age, and a dashed line to
    // where that POI slot respawned
    recentCaptures(episode, t, drawing.star_frames || 1).forEach(function (capture) {
      var c = centre(capture[1]), to = centre(capture[2]);
      el("line", {x1: c[0], y1: c[1], x2: to[0], y2: to[1], stroke: POI_COLOUR,
                  "stroke-dasharray": "5 4", "class": "respawn"}, svg);
      el("polygon", {points: star(c[0], c[1], (19 - 2 * capture[3]) * CELL / 40),
                     fill: "#ffd700", stroke: "#b8860b", "class": "capture"}, svg);
    });
    episode.pois[t].forEach(function (poi, slot) {
      var c = centre(poi);
      el("rect", {x: c[0] - 11, y: c[1] - 11, width: 22, height: 22, fill: "#c7e9c0",
                  stroke: POI_COLOUR, "stroke-width": 2, "class": "poi"}, svg);
      el("text", {x: c[0], y: c[1] + 4, fill: POI_COLOUR, "font-size": 10,
                  "text-anchor": "middle"}, svg).textContent = slot;
    });
    for (var i = 0; i < 4; i++) {
      var trail = [];
      for (var s = Math.max(0, t - 8); s <= t; s++) { trail.push(centre(episode.rovers[s][i], i)); }
      el("polyline", {points: trail.map(function (p) { return p.join(","); }).join(" "),
                      fill: "none", stroke: COLOURS[i], "stroke-width": 2}, svg);
      var here = trail[trail.length - 1];
      if (t < episode.aims.length) {  // its target: a thin line, labelled >P or >R1-R3
        var aim = centre(episode.aims[t][i]);
        el("line", {x1: here[0], y1: here[1], x2: aim[0], y2: aim[1], stroke: COLOURS[i],
                    "stroke-width": 1, "class": "aim"}, svg);
        el("text", {x: here[0] + 6, y: here[1] - 8, fill: COLOURS[i], "font-size": 10,
                    "class": "target"}, svg).textContent = names[episode.targets[t][i]] || "";
      }
      el("circle", {cx: here[0], cy: here[1], r: 6.5, fill: COLOURS[i], stroke: "black",
                    "class": "rover"}, svg);
      el("text", {x: here[0], y: here[1] + 3.5, fill: "white", "font-size": 9,
                  "font-weight": "bold", "text-anchor": "middle", "class": "rover-number"},
         svg).textContent = i;
    }
    caption.textContent = frameCaption(episode, t);
  }
  function addReplay(container, replay) {
    var drawing = replay.drawing || {};
    var box = document.createElement("div");
    box.className = "replay";
    var heading = document.createElement("div");
    heading.textContent = replay.title + (replay.stored_score === null ? "" :
      " (stored score " + replay.stored_score + ")") +
      (replay.database ? ", from " + replay.database : "");
    var size = 10 * CELL + 2 * MARGIN, steps = replay.episode.rewards.length;
    var svg = el("svg", {width: size, height: size, viewBox: "0 0 " + size + " " + size,
                         "class": "replay-svg", "font-family": "sans-serif"});
    var caption = document.createElement("div");
    caption.className = "replay-caption";
    var play = document.createElement("button");
    var slider = document.createElement("input");
    slider.type = "range"; slider.min = 0; slider.max = steps; slider.value = 0;
    var legend = document.createElement("div");
    legend.className = "replay-legend";
    legend.style.cssText = "font-size:12px;color:#555;margin-top:4px";
    (drawing.legend || []).forEach(function (line) {
      var row = document.createElement("div");
      row.textContent = line;
      legend.appendChild(row);
    });
    var t = 0, timer = null;
    function show(step) {
      t = step; slider.value = step; drawFrame(svg, replay.episode, drawing, t, caption);
    }
    function stop() { clearInterval(timer); timer = null; play.textContent = "play"; }
    play.textContent = "play";
    play.addEventListener("click", function () {
      if (timer) { stop(); return; }
      if (t >= steps) { show(0); }
      play.textContent = "pause";
      timer = setInterval(function () { if (t >= steps) { stop(); } else { show(t + 1); } },
                          120);
    });
    slider.addEventListener("input", function () { stop(); show(parseInt(slider.value, 10)); });
    [heading, svg, caption, play, slider, legend].forEach(function (n) { box.appendChild(n); });
    container.appendChild(box);
    show(Math.round(steps / 2));  // a frame mid-episode: rovers, trails and targets all visible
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
