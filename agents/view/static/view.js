// minifab live view: draws the frames of /ws on a canvas. Exposes window.minifabView for tests and tools.
"use strict";
const PALETTE = ["#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22",
                 "#7f7f7f", "#393b79", "#637939", "#8c6d31"];
const TRAIL_S = 3.0;
const view = window.minifabView = {
  info: null, frame: null, frames: 0, fps: 0, drawn: {}, heldDrawn: {}, transform: null, colours: {},
  alarm: false, connected: false, send: null,
};
const canvas = document.getElementById("platen");
const ctx = canvas.getContext("2d");
const drawTimes = [];
let trails = {};
let lastT = null;
let dragging = false;

const naturally = new Intl.Collator(undefined, { numeric: true }).compare;

function colour(name) {
  if (!(name in view.colours)) {  // colours follow the couriers' sorted ids (C1, C2, …, C10), whoever came first
    const names = [...Object.keys(view.colours), name].sort(naturally);
    view.colours = {};
    names.forEach((n, i) => { view.colours[n] = PALETTE[i % PALETTE.length]; });
  }
  return view.colours[name];
}

function layoutCanvas() {
  const info = view.info;
  if (!info) return;
  const [x0, y0, x1, y1] = info.layout.bounds;
  const width = Math.max(400, Math.floor(canvas.parentElement.clientWidth));
  const pad = 24;
  const s = (width - 2 * pad) / (x1 - x0);
  const height = Math.ceil(s * (y1 - y0) + 2 * pad);
  canvas.width = width;
  canvas.height = height;
  canvas.style.height = height + "px";
  view.transform = { s: s, ox: pad - s * x0, oy: height - pad + s * y0 };
  if (view.frame) draw(view.frame);
}

function px(x, y) {
  const T = view.transform;
  return [T.ox + T.s * x, T.oy - T.s * y];
}

function path(points) {
  ctx.beginPath();
  points.forEach((p, i) => { const [u, v] = px(p[0], p[1]); if (i) ctx.lineTo(u, v); else ctx.moveTo(u, v); });
  ctx.closePath();
}

function corners(x, y, th, w, d) {
  const c = Math.cos(th), s = Math.sin(th);
  return [[-w / 2, -d / 2], [w / 2, -d / 2], [w / 2, d / 2], [-w / 2, d / 2]].map(
    ([a, b]) => [x + c * a - s * b, y + s * a + c * b]);
}

function alpha(hex, a) {
  const n = parseInt(hex.slice(1), 16);
  return `rgba(${(n >> 16) & 255},${(n >> 8) & 255},${n & 255},${a})`;
}

function label(text, u, v, font, fill) {
  ctx.font = font;
  ctx.textAlign = "center";
  ctx.textBaseline = "middle";
  ctx.lineWidth = 3;
  ctx.strokeStyle = "rgba(255,255,255,0.9)";
  ctx.strokeText(text, u, v);
  ctx.fillStyle = fill;
  ctx.fillText(text, u, v);
}

function draw(f) {
  const L = view.info.layout;
  const T = view.transform;
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.fillStyle = "#ffffff";
  ctx.fillRect(0, 0, canvas.width, canvas.height);
  ctx.setLineDash([]);
  for (const [x0, y0, x1, y1] of L.tiles) {
    const [u0, v0] = px(x0, y1);
    ctx.fillStyle = "#ecece8";
    ctx.fillRect(u0, v0, T.s * (x1 - x0), T.s * (y1 - y0));
    ctx.strokeStyle = "#c4c4bf";
    ctx.lineWidth = 1;
    ctx.strokeRect(u0, v0, T.s * (x1 - x0), T.s * (y1 - y0));
  }
  const names = Object.keys(f.couriers).sort(naturally);
  names.forEach(colour);
  const holders = {};
  for (const n of names) for (const a of f.couriers[n].held) (holders[a] = holders[a] || []).push(n);
  view.heldDrawn = holders;
  const polygons = {};
  for (const area of L.areas) polygons[area.id] = area.polygon;
  for (const area of L.areas) {
    const who = holders[area.id];
    if (who) {
      path(area.polygon);
      ctx.fillStyle = who.length > 1 ? "rgba(229,57,53,0.55)" : alpha(colour(who[0]), 0.3);
      ctx.fill();
    }
  }
  for (const area of L.areas) {  // outlines: thin, grey, solid
    path(area.polygon);
    ctx.strokeStyle = "#9a9a96";
    ctx.lineWidth = 1;
    ctx.stroke();
  }
  ctx.setLineDash([7, 5]);  // areas asked for and not granted yet: dashed, in the courier's colour
  for (const n of names) {
    for (const a of f.couriers[n].waits_for) {
      if (!polygons[a]) continue;
      path(polygons[a]);
      ctx.strokeStyle = colour(n);
      ctx.lineWidth = 2.5;
      ctx.stroke();
    }
  }
  ctx.setLineDash([]);
  for (const st of L.stations) {
    const [u, v] = px(st.pose[0], st.pose[1]);
    ctx.fillStyle = "#37474f";
    ctx.fillRect(u - 4, v - 4, 8, 8);
    label(st.id, u, v + 13, "11px system-ui, sans-serif", "#37474f");
  }
  // trails: the last seconds of every courier's path, thick, rounded, in its colour
  const t = f.t === null ? 0 : f.t;
  if (lastT !== null && (t < lastT - 1e-6 || t > lastT + 0.6)) trails = {};  // a seek: start over
  lastT = t;
  for (const n of names) {
    const c = f.couriers[n];
    if (!c.x) continue;
    const trail = trails[n] = trails[n] || [];
    if (!trail.length || trail[trail.length - 1][0] !== c.t) trail.push([c.t, c.x[0], c.x[1]]);
    while (trail.length && trail[0][0] < t - TRAIL_S) trail.shift();
    if (trail.length > 1) {
      ctx.beginPath();
      trail.forEach((p, i) => { const [u, v] = px(p[1], p[2]); if (i) ctx.lineTo(u, v); else ctx.moveTo(u, v); });
      ctx.strokeStyle = alpha(colour(n), 0.75);
      ctx.lineWidth = 3;
      ctx.lineJoin = "round";
      ctx.lineCap = "round";
      ctx.stroke();
    }
  }
  for (const cyc of f.cycles) {  // wait-for cycles (under the couriers): red dashed lines from each waiter to the one it waits for
    ctx.setLineDash([5, 4]);
    ctx.strokeStyle = "#d50000";
    ctx.lineWidth = 2.5;
    cyc.cycle.forEach((a, i) => {
      const b = cyc.cycle[(i + 1) % cyc.cycle.length];
      const pa = f.couriers[a] && f.couriers[a].x, pb = f.couriers[b] && f.couriers[b].x;
      if (!pa || !pb) return;
      const [ua, va] = px(pa[0], pa[1]), [ub, vb] = px(pb[0], pb[1]);
      ctx.beginPath();
      ctx.moveTo(ua, va);
      ctx.lineTo(ub, vb);
      ctx.stroke();
    });
    ctx.setLineDash([]);
  }
  const flagged = new Set([...f.verdict.colliding_now, ...f.verdict.violating_now]);
  const [w, d] = L.footprint;
  const drawn = {};
  for (const n of names) {
    const c = f.couriers[n];
    if (!c.x) continue;
    const [x, y, th] = c.x;
    path(corners(x, y, th, w, d));
    ctx.fillStyle = colour(n);
    ctx.fill();
    ctx.strokeStyle = flagged.has(n) ? "#d50000" : "#111";
    ctx.lineWidth = flagged.has(n) ? 4 : 1.2;
    ctx.stroke();
    const [u, v] = px(x, y);
    const [hu, hv] = px(x + Math.cos(th) * w / 2, y + Math.sin(th) * w / 2);
    ctx.beginPath();  // heading: centre to the front edge
    ctx.moveTo(u, v);
    ctx.lineTo(hu, hv);
    ctx.strokeStyle = "#ffffff";
    ctx.lineWidth = 2.5;
    ctx.stroke();
    label(n, u, v - T.s * Math.hypot(w, d) / 2 - 9, "bold 14px system-ui, sans-serif", colour(n));
    drawn[n] = { t: c.t, x: x, y: y, theta: th, u: u, v: v };
  }
  view.drawn = drawn;
  view.drawnT = f.t;
  const now = performance.now();
  drawTimes.push(now);
  while (drawTimes.length && drawTimes[0] < now - 1000) drawTimes.shift();
  view.fps = drawTimes.length;
  view.frames += 1;
}

function row(cells) {
  const tr = document.createElement("tr");
  for (const cell of cells) {
    const td = document.createElement("td");
    if (cell instanceof Node) td.appendChild(cell); else td.textContent = cell;
    tr.appendChild(td);
  }
  return tr;
}

function definitions(el, pairs) {
  el.replaceChildren();
  for (const [k, v, bad] of pairs) {
    const dt = document.createElement("dt"); dt.textContent = k;
    const dd = document.createElement("dd"); dd.textContent = v;
    if (bad) dd.className = "bad";
    el.append(dt, dd);
  }
}

function fmt(x, digits) { return x === null || x === undefined ? "–" : Number(x).toFixed(digits); }

function panel(f) {
  document.getElementById("clock").textContent = `t = ${fmt(f.t, 2)} s`;
  const body = document.querySelector("#couriers tbody");
  body.replaceChildren();
  for (const [n, c] of Object.entries(f.couriers).sort((a, b) => naturally(a[0], b[0]))) {
    const sw = document.createElement("span"); sw.className = "swatch"; sw.style.background = colour(n);
    let waits = c.waits_for.join(", ");
    if (c.blocked_by.length) waits += ` (held by ${c.blocked_by.join(", ")})`;
    body.appendChild(row([sw, n, c.mission ? `→ ${c.mission}` : "idle", c.held.join(", ") || "–", waits || "–"]));
  }
  const cycles = document.getElementById("cycles");
  cycles.replaceChildren();
  for (const cyc of f.cycles) {
    const li = document.createElement("li");
    li.textContent = cyc.cycle.join(" → ") + " → " + cyc.cycle[0] + ` (${cyc.source})`;
    li.className = "bad";
    cycles.appendChild(li);
  }
  if (!f.cycles.length) cycles.innerHTML = "<li>none</li>";
  const m = f.metrics, lat = m.acquire_latency_ms;
  definitions(document.getElementById("metrics"), [
    ["missions", `${m.missions}`],
    ["missions / min", `${fmt(m.missions_per_min, 1)} (missions ÷ ${fmt(m.span_s, 1)} s recorded)`],
    ["acquire p50 / p99", `${fmt(lat.p50, 1)} / ${fmt(lat.p99, 1)} ms (${lat.count})`],
    ["longest wait", `${fmt(m.longest_wait_s, 2)} s`],
    ["loop overruns", `${m.overruns} of ${m.ticks}` + (m.overrun_fraction === null ? "" :
      ` (${fmt(100 * m.overrun_fraction, 2)} %)`)],
    ["deadlocks", `${m.deadlocks_detected} detected, ${m.deadlocks_resolved} resolved`],
    ["page", `${view.fps} frames/s`],
  ]);
  const v = f.verdict;
  definitions(document.getElementById("verdict"), [
    ["verdict", v.clean ? "clean" : "VIOLATIONS", !v.clean],
    ["collisions", `${v.collisions}`, v.collisions > 0],
    ["area violations", `${v.area_violations}`, v.area_violations > 0],
    ["overlaps", `${v.reservation_overlaps}`, v.reservation_overlaps > 0],
    ["stuck", `${v.stuck}`, v.stuck > 0],
  ]);
  view.alarm = !v.clean;
  document.body.classList.toggle("alarm", !v.clean);
  const banner = document.getElementById("banner");
  banner.hidden = v.clean;
  banner.replaceChildren();
  for (const line of v.alarms) {
    const div = document.createElement("div"); div.textContent = line; banner.appendChild(div);
  }
  if (f.playback) {
    const p = f.playback;
    document.getElementById("play").textContent = p.playing ? "pause" : "play";
    document.getElementById("span").textContent = `${fmt(p.t - p.t0, 2)} / ${fmt(p.t1 - p.t0, 2)} s`;
    if (!dragging) document.getElementById("slider").value = p.t;
    view.playback = p;
  }
}

function onFrame(f) {
  view.frame = f;
  if (!view.transform) return;
  draw(f);
  panel(f);
}

function connect() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  view.send = (msg) => { if (ws.readyState === WebSocket.OPEN) ws.send(JSON.stringify(msg)); };
  ws.onopen = () => { view.connected = true; document.getElementById("status").textContent = "connected"; };
  ws.onmessage = (event) => onFrame(JSON.parse(event.data));
  ws.onclose = () => {
    view.connected = false;
    document.getElementById("status").textContent = "disconnected: retrying…";
    setTimeout(connect, 1000);
  };
}

function controls(info) {
  if (info.mode !== "replay") return;
  document.getElementById("controls").hidden = false;
  const slider = document.getElementById("slider");
  slider.min = info.t0; slider.max = info.t1; slider.step = 0.01;
  slider.addEventListener("pointerdown", () => { dragging = true; });
  slider.addEventListener("pointerup", () => { dragging = false; });
  slider.addEventListener("input", () => view.send({ cmd: "seek", t: Number(slider.value) }));
  slider.addEventListener("change", () => { dragging = false; view.send({ cmd: "seek", t: Number(slider.value) }); });
  document.getElementById("play").addEventListener("click", () => {
    view.send({ cmd: view.playback && view.playback.playing ? "pause" : "play" });
  });
  document.getElementById("speed").addEventListener("change", (e) => view.send({
    cmd: "speed", speed: Number(e.target.value) }));
}

async function init() {
  const info = await (await fetch("/api/info")).json();
  view.info = info;
  document.getElementById("title").textContent =
    `minifab ${info.mode === "replay" ? "replay" : "live"}: ${info.layout.name}` +
    (info.factory ? ` (factory ${info.factory})` : "");
  controls(info);
  layoutCanvas();
  window.addEventListener("resize", layoutCanvas);
  connect();
}

init();
