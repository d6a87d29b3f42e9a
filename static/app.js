// touchtrace dashboard: plain JS, no build step. Talks to the REST API and two WebSockets:
// /api/events (cell status, ~10 Hz) and /api/runs/{id}/stream (snapshot, then every event, then end).
"use strict";

const TIP_RADIUS_MM = 2.5;
const FORCE_FULL_G = 170;

const state = {
  shapes: new Map(),        // name -> summary
  outlines: new Map(),      // name -> [[x, y], ...]
  runId: null,              // the run on screen
  run: null,                // its latest status
  shape: null,              // its shape name
  points: [],               // [{x_mm, y_mm, ...}], snapshot + point messages
  tangents: [],
  mode: null,
  ended: false,
  zeroSets: [],             // [{closed, points}] of the fit on screen
  fitLabel: "",
  stick: null,              // {x_mm, y_mm, fx_g, fy_g} from /api/events
  activeRunId: null,
  streamStatus: "–",
  streamMessages: 0,
  reconnects: 0,
};
window.touchtrace = { state };

// -- small helpers ----------------------------------------------------------------------------------
const $ = (sel) => document.querySelector(sel);
const fmt = (v, digits = 2) => (v === null || v === undefined || Number.isNaN(v) ? "–" : Number(v).toFixed(digits));
const wsUrl = (path) => `${location.protocol === "https:" ? "wss" : "ws"}://${location.host}${path}`;

async function api(path, options = {}) {
  const init = { ...options, headers: { "Content-Type": "application/json", ...(options.headers || {}) } };
  if (init.body && typeof init.body !== "string") init.body = JSON.stringify(init.body);
  const res = await fetch(path, init);
  const text = await res.text();
  let data = null;
  try { data = text ? JSON.parse(text) : null; } catch { data = text; }
  if (!res.ok) {
    let detail = data && data.detail !== undefined ? data.detail : text;
    if (Array.isArray(detail)) detail = detail.map((d) => `${(d.loc || []).slice(1).join(".")}: ${d.msg}`).join("; ");
    throw new Error(`${res.status}: ${detail}`);
  }
  return data;
}

function say(el, text, isError = false) {
  el.textContent = text;
  el.classList.toggle("error", isError);
}

// -- tabs: one per <section class="panel" data-tab="...">; a later panel (localization) just adds a section
function setupTabs() {
  const nav = $("#tabs");
  const panels = [...document.querySelectorAll("section.panel[data-tab]")];
  for (const panel of panels) {
    const b = document.createElement("button");
    b.type = "button";
    b.textContent = panel.dataset.tab;
    b.setAttribute("role", "tab");
    b.dataset.target = panel.id;
    b.addEventListener("click", () => showTab(panel.id));
    nav.appendChild(b);
  }
  showTab(panels[0].id);
}

function showTab(id) {
  for (const panel of document.querySelectorAll("section.panel[data-tab]")) panel.hidden = panel.id !== id;
  for (const b of document.querySelectorAll("#tabs button")) b.setAttribute("aria-selected", String(b.dataset.target === id));
  if (id === "panel-history") loadHistory();
  if (id === "panel-calibration") loadCalibrations();
  document.dispatchEvent(new CustomEvent("touchtrace:tab", { detail: id })); // other panels' scripts listen
  requestDraw();
}

// -- the contour view: world mm, y up; pan by dragging, zoom with the wheel ---------------------------
const view = { cx: 380, cy: 0, scale: 3 }; // scale: px per mm
window.touchtrace.view = view;
const canvas = $("#contour");
const ctx = canvas.getContext("2d");

function toScreen(x, y) {
  return [(x - view.cx) * view.scale + canvas.width / 2, canvas.height / 2 - (y - view.cy) * view.scale];
}

function toWorld(px, py) {
  return [(px - canvas.width / 2) / view.scale + view.cx, view.cy - (py - canvas.height / 2) / view.scale];
}

function canvasXY(ev) {
  const r = canvas.getBoundingClientRect();
  return [(ev.clientX - r.left) * (canvas.width / r.width), (ev.clientY - r.top) * (canvas.height / r.height)];
}

function fitView() {
  const pts = state.outlines.get(state.shape) || state.points.map((p) => [p.x_mm, p.y_mm]);
  if (!pts.length) return;
  let [x0, y0, x1, y1] = [Infinity, Infinity, -Infinity, -Infinity];
  for (const [x, y] of pts) { x0 = Math.min(x0, x); y0 = Math.min(y0, y); x1 = Math.max(x1, x); y1 = Math.max(y1, y); }
  view.cx = (x0 + x1) / 2;
  view.cy = (y0 + y1) / 2;
  view.scale = 0.85 * Math.min(canvas.width / Math.max(x1 - x0, 1), canvas.height / Math.max(y1 - y0, 1));
  requestDraw();
}

function setupPanZoom() {
  let drag = null;
  canvas.addEventListener("pointerdown", (ev) => {
    drag = { xy: canvasXY(ev), cx: view.cx, cy: view.cy };
    canvas.setPointerCapture(ev.pointerId);
    canvas.classList.add("dragging");
  });
  canvas.addEventListener("pointermove", (ev) => {
    if (!drag) return;
    const [x, y] = canvasXY(ev);
    view.cx = drag.cx - (x - drag.xy[0]) / view.scale;
    view.cy = drag.cy + (y - drag.xy[1]) / view.scale;
    requestDraw();
  });
  const end = () => { drag = null; canvas.classList.remove("dragging"); };
  canvas.addEventListener("pointerup", end);
  canvas.addEventListener("pointercancel", end);
  canvas.addEventListener("wheel", (ev) => {
    ev.preventDefault();
    const [px, py] = canvasXY(ev);
    const [wx, wy] = toWorld(px, py);
    view.scale = Math.min(2000, Math.max(0.2, view.scale * Math.exp(-ev.deltaY * 0.0015)));
    // keep the point under the cursor where it is
    view.cx = wx - (px - canvas.width / 2) / view.scale;
    view.cy = wy + (py - canvas.height / 2) / view.scale;
    requestDraw();
  }, { passive: false });
  $("#fit-view").addEventListener("click", fitView);
}

function polyline(points, close) {
  if (!points.length) return;
  ctx.beginPath();
  const [x0, y0] = toScreen(points[0][0], points[0][1]);
  ctx.moveTo(x0, y0);
  for (let i = 1; i < points.length; i++) {
    const [x, y] = toScreen(points[i][0], points[i][1]);
    ctx.lineTo(x, y);
  }
  if (close) ctx.closePath();
  ctx.stroke();
}

function drawGrid() {
  const stepMm = [1, 2, 5, 10, 20, 50, 100].find((s) => s * view.scale >= 40) || 100;
  const [wx0, wy1] = toWorld(0, 0);
  const [wx1, wy0] = toWorld(canvas.width, canvas.height);
  ctx.strokeStyle = "#eceff3";
  ctx.lineWidth = 1;
  ctx.fillStyle = "#9aa3ae";
  ctx.font = "11px system-ui";
  for (let x = Math.ceil(wx0 / stepMm) * stepMm; x <= wx1; x += stepMm) {
    const [sx] = toScreen(x, 0);
    ctx.beginPath(); ctx.moveTo(sx, 0); ctx.lineTo(sx, canvas.height); ctx.stroke();
    ctx.fillText(`${x}`, sx + 2, canvas.height - 4);
  }
  for (let y = Math.ceil(wy0 / stepMm) * stepMm; y <= wy1; y += stepMm) {
    const [, sy] = toScreen(0, y);
    ctx.beginPath(); ctx.moveTo(0, sy); ctx.lineTo(canvas.width, sy); ctx.stroke();
    ctx.fillText(`${y}`, 2, sy - 2);
  }
}

function drawStick() {
  const s = state.stick;
  if (!s || s.x_mm === undefined || s.x_mm === null) return;
  const [sx, sy] = toScreen(s.x_mm, s.y_mm);
  ctx.strokeStyle = "#cf222e";
  ctx.fillStyle = "rgba(207, 34, 46, 0.12)";
  ctx.lineWidth = 1.5;
  ctx.beginPath();
  ctx.arc(sx, sy, Math.max(3, TIP_RADIUS_MM * view.scale), 0, 2 * Math.PI);
  ctx.fill(); ctx.stroke();
  const fx = s.fx_g || 0, fy = s.fy_g || 0;
  const f = Math.hypot(fx, fy);
  if (f > 0) {
    const len = 60 * Math.min(f, FORCE_FULL_G) / FORCE_FULL_G;
    const ux = fx / f, uy = -fy / f; // screen y points down
    const ex = sx + ux * len, ey = sy + uy * len;
    ctx.beginPath(); ctx.moveTo(sx, sy); ctx.lineTo(ex, ey); ctx.stroke();
    ctx.beginPath();
    ctx.moveTo(ex, ey);
    ctx.lineTo(ex - 8 * ux + 4 * uy, ey - 8 * uy - 4 * ux);
    ctx.lineTo(ex - 8 * ux - 4 * uy, ey - 8 * uy + 4 * ux);
    ctx.closePath();
    ctx.fillStyle = "#cf222e";
    ctx.fill();
    ctx.fillText(`${f.toFixed(0)} g`, ex + 4, ey);
  }
  if (state.mode) {
    ctx.fillStyle = "#1d2430";
    ctx.font = "12px system-ui";
    ctx.fillText(state.mode, sx + 10, sy - 10);
  }
}

function drawContour() {
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  drawGrid();
  const outline = state.outlines.get(state.shape);
  if (outline) {
    ctx.strokeStyle = "#8c959f";
    ctx.lineWidth = 6;
    ctx.globalAlpha = 0.35;
    polyline(outline, true);
    ctx.globalAlpha = 1;
  }
  ctx.strokeStyle = "#1f6feb";
  ctx.lineWidth = 1.5;
  polyline(state.points.map((p) => [p.x_mm, p.y_mm]), false);
  if (state.points.length) {
    ctx.fillStyle = "#1f6feb";
    const last = state.points[state.points.length - 1];
    const [lx, ly] = toScreen(last.x_mm, last.y_mm);
    ctx.fillRect(lx - 2, ly - 2, 4, 4);
  }
  ctx.strokeStyle = "#e36209";
  ctx.lineWidth = 1.5;
  for (const line of state.zeroSets) polyline(line.points, line.closed);
  if (state.fitLabel) {
    ctx.font = "12px system-ui";
    const w = ctx.measureText(state.fitLabel).width;
    ctx.fillStyle = "rgba(255, 255, 255, 0.85)";
    ctx.fillRect(canvas.width - w - 16, 6, w + 10, 18);
    ctx.fillStyle = "#e36209";
    ctx.fillText(state.fitLabel, canvas.width - w - 11, 19);
  }
  drawStick();
}

// -- line plots against arc length -------------------------------------------------------------------
function drawPlot(el, xs, ys, color, unit) {
  const c = el.getContext("2d");
  const W = el.width, H = el.height, L = 52, B = 22, T = 8, R = 8;
  c.clearRect(0, 0, W, H);
  c.strokeStyle = "#d9dde3";
  c.strokeRect(L, T, W - L - R, H - T - B);
  c.fillStyle = "#6b7380";
  c.font = "11px system-ui";
  if (xs.length < 2) { c.fillText("no data yet", L + 8, T + 16); return; }
  let x0 = Math.min(...xs), x1 = Math.max(...xs), y0 = Math.min(...ys), y1 = Math.max(...ys);
  if (x1 - x0 < 1e-9) x1 = x0 + 1;
  if (y1 - y0 < 1e-9) { y0 -= 1; y1 += 1; }
  const pad = 0.05 * (y1 - y0); y0 -= pad; y1 += pad;
  const sx = (x) => L + (x - x0) / (x1 - x0) * (W - L - R);
  const sy = (y) => T + (1 - (y - y0) / (y1 - y0)) * (H - T - B);
  c.fillText(y1.toPrecision(3), 2, T + 10);
  c.fillText(y0.toPrecision(3), 2, H - B);
  c.fillText(unit, 2, H / 2);
  c.fillText(`${x0.toFixed(0)} mm`, L, H - 6);
  c.fillText(`${x1.toFixed(0)} mm`, W - R - 50, H - 6);
  c.strokeStyle = color;
  c.lineWidth = 1.2;
  c.beginPath();
  c.moveTo(sx(xs[0]), sy(ys[0]));
  for (let i = 1; i < xs.length; i++) c.lineTo(sx(xs[i]), sy(ys[i]));
  c.stroke();
}

function drawPlots() {
  const s = state.tangents.map((t) => t.s_mm);
  drawPlot($("#plot-curvature"), s, state.tangents.map((t) => t.curvature_per_mm), "#8250df", "1/mm");
  drawPlot($("#plot-speed"), s, state.tangents.map((t) => t.speed_mm_s), "#1a7f37", "mm/s");
}

// At most DRAW_HZ redraws a second, however fast points come: the dashboard may run on the cell's PC.
const DRAW_HZ = 20;
let drawPending = false, lastDraw = 0;
function requestDraw() {
  if (drawPending) return;
  drawPending = true;
  const wait = Math.max(0, lastDraw + 1000 / DRAW_HZ - performance.now());
  setTimeout(() => requestAnimationFrame(() => {
    drawPending = false;
    lastDraw = performance.now();
    drawContour();
    drawPlots();
    renderCounters();
  }), wait);
}

// -- counters and figures --------------------------------------------------------------------------------
function renderCounters() {
  const run = state.run;
  const c = (run && run.counters) || {};
  $("#c-run").textContent = state.runId === null ? "–" : `#${state.runId} ${state.shape || ""}`;
  $("#c-mode").textContent = state.mode || c.mode || "–";
  $("#c-points").textContent = String(state.points.length);
  $("#c-stored").textContent = c.points_stored === undefined ? "–" : String(c.points_stored);
  const t = state.tangents[state.tangents.length - 1];
  $("#c-s").textContent = t ? `${fmt(t.s_mm, 1)} mm` : "–";
  $("#c-speed").textContent = t ? `${fmt(t.speed_mm_s, 2)} mm/s` : "–";
  $("#c-kappa").textContent = t ? `${fmt(t.curvature_per_mm, 4)} /mm` : "–";
  const s = state.stick;
  $("#c-force").textContent = s && s.fx_g !== null && s.fx_g !== undefined ? `${fmt(Math.hypot(s.fx_g, s.fy_g), 0)} g` : "–";
  $("#c-stream").textContent = state.streamStatus;
  const st = $("#run-state");
  const name = run ? run.state : "idle";
  st.textContent = name;
  st.className = `state ${name}`;
  renderFigures(run);
}

function renderFigures(run) {
  const box = $("#figures");
  box.replaceChildren();
  if (!run || !run.figures) return;
  const f = run.figures, e = f.errors || {};
  const rows = [
    ["max error", e.max_error_mm, "mm", 3], ["p99 error", e.p99_error_mm, "mm", 3], ["RMS error", e.rms_error_mm, "mm", 3],
    ["coverage gap", e.coverage_gap_mm, "mm", 2], ["zig-zags", e.zigzags_per_100mm, "/100 mm", 1],
    ["duration", f.duration_s, "s", 1], ["points", f.points, "", 0], ["calibrated", f.calibrated ? 1 : 0, "", 0],
  ];
  const table = document.createElement("table");
  for (const [label, v, unit, d] of rows) {
    if (v === undefined || v === null) continue;
    const tr = table.insertRow();
    tr.insertCell().textContent = label;
    tr.insertCell().textContent = label === "calibrated" ? (v ? "yes" : "no") : `${fmt(v, d)} ${unit}`;
  }
  box.appendChild(table);
  if (run.reason) {
    const p = document.createElement("p");
    p.className = "hint";
    p.textContent = run.reason;
    box.appendChild(p);
  }
}

function setRunningUI() {
  const running = state.activeRunId !== null;
  $("#start").disabled = running;
  $("#stop").disabled = !running;
}

// -- the run stream, reconnecting until the run's end message ----------------------------------------------
let stream = null;
let showing = 0; // the newest showRun call; an older one still awaiting gives way

async function showRun(runId, shape) {
  if (state.runId === runId && !state.ended && (stream || showing)) return; // already on it
  const mine = ++showing;
  if (stream) { stream.close(true); stream = null; }
  Object.assign(state, { runId, shape, points: [], tangents: [], mode: null, ended: false, zeroSets: [], fitLabel: "", run: null });
  $("#view-title").textContent = `Run #${runId} — ${shape}`;
  await ensureOutline(shape);
  if (mine !== showing) return;
  fitView();
  stream = openStream(runId);
}

function openStream(runId) {
  let ws = null, closedByUs = false, delay = 250, timer = null;
  const connect = () => {
    state.streamStatus = "connecting";
    ws = new WebSocket(wsUrl(`/api/runs/${runId}/stream`));
    ws.onopen = () => { state.streamStatus = "live"; delay = 250; requestDraw(); };
    ws.onmessage = (ev) => { if (state.runId === runId) onStreamMessage(JSON.parse(ev.data)); };
    ws.onclose = () => {
      if (closedByUs || state.ended || state.runId !== runId) { state.streamStatus = state.ended ? "ended" : "closed"; requestDraw(); return; }
      state.streamStatus = `reconnecting in ${(delay / 1000).toFixed(1)} s`;
      state.reconnects += 1;
      requestDraw();
      timer = setTimeout(connect, delay);
      delay = Math.min(delay * 2, 5000);
    };
  };
  connect();
  return {
    close(byUs) { closedByUs = byUs; clearTimeout(timer); if (ws) ws.close(); },
    socket: () => ws,
  };
}

function onStreamMessage(msg) {
  state.streamMessages += 1;
  switch (msg.type) {
    case "snapshot":
      state.points = msg.points;
      state.tangents = msg.tangents;
      state.mode = msg.modes.length ? msg.modes[msg.modes.length - 1].mode : null;
      state.run = msg.run;
      break;
    case "point": state.points.push(msg); break;
    case "tangent": state.tangents.push(msg); break;
    case "mode": state.mode = msg.mode; break;
    case "state": state.run = msg.run; break;
    case "end":
      state.run = msg.run;
      state.ended = true;
      say($("#run-message"), `run #${msg.run.id} ${msg.state}${msg.reason ? `: ${msg.reason}` : ""}`);
      if (state.activeRunId === msg.run.id) state.activeRunId = null;
      setRunningUI();
      if (!$("#panel-history").hidden) loadHistory();
      break;
    default: break;
  }
  requestDraw();
}

// -- cell status over /api/events -----------------------------------------------------------------------
function connectEvents() {
  let delay = 250;
  const link = $("#events-link");
  const connect = () => {
    const ws = new WebSocket(wsUrl("/api/events"));
    ws.onopen = () => { link.className = "badge on"; delay = 250; };
    ws.onmessage = (ev) => onEvent(JSON.parse(ev.data));
    ws.onclose = () => {
      link.className = "badge off";
      setTimeout(connect, delay);
      delay = Math.min(delay * 2, 5000);
    };
  };
  connect();
}

function onEvent(msg) {
  document.dispatchEvent(new CustomEvent("touchtrace:event", { detail: msg })); // e.g. static/localize.js
  if (msg.type === "status") {
    const d = msg.devices;
    $("#hardware").textContent = d.simulated ? `simulated cell ×${d.time_scale}` : "real cell";
    $("#dev-joystick").className = `badge ${d.joystick.connected ? "on" : "off"}`;
    $("#dev-robot").className = `badge ${d.robot.connected ? "on" : "off"}`;
    const wrist = $("#dev-wrist");
    if (wrist && d.wrist) { wrist.hidden = false; wrist.className = `badge ${d.wrist.connected ? "on" : "off"}`; }
    state.stick = msg.stick;
    const active = msg.active_run;
    state.activeRunId = active ? active.id : null;
    if (active && active.id === state.runId && !state.ended) state.run = active;
    if (active && state.runId !== active.id && !state.following) {
      state.following = true; // a run started elsewhere (curl, another browser): show it
      showRun(active.id, active.shape).finally(() => { state.following = false; });
    }
    setRunningUI();
    requestDraw();
  } else if (msg.type === "fit" && msg.state !== "running") {
    if (!$("#panel-history").hidden) loadHistory();
  } else if (msg.type === "calibration") {
    if (!$("#panel-calibration").hidden) loadCalibrations();
  }
}

// -- shapes and the run form -------------------------------------------------------------------------------
async function ensureOutline(name) {
  if (!name || state.outlines.has(name)) return;
  try {
    const d = await api(`/api/shapes/${encodeURIComponent(name)}?spacing_mm=0.5`);
    state.outlines.set(name, d.outline_mm);
  } catch (err) {
    console.warn("outline", name, err);
  }
}

async function loadForm() {
  const [shapes, options] = await Promise.all([api("/api/shapes"), api("/api/estimators")]);
  const sel = $("#shape");
  sel.replaceChildren();
  for (const s of shapes) {
    state.shapes.set(s.name, s);
    const o = new Option(`${s.name} (${s.perimeter_mm.toFixed(0)} mm${s.builtin ? "" : ", custom"})`, s.name);
    sel.add(o);
  }
  const est = $("#estimator");
  est.replaceChildren();
  for (const name of options.estimators) est.add(new Option(name === options.default ? `${name} (default)` : name, name));
  est.value = options.default;
  sel.addEventListener("change", async () => {
    if (state.activeRunId !== null) return;
    state.shape = sel.value;
    await ensureOutline(sel.value);
    fitView();
  });
  if (state.runId === null) {
    state.shape = sel.value;
    await ensureOutline(sel.value);
    fitView();
  }
}

function setupForm() {
  const msg = $("#run-message");
  $("#run-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    $("#start").disabled = true;
    say(msg, "starting…");
    const body = {
      shape: $("#shape").value,
      speed_mm_s: Number($("#speed").value),
      estimator: $("#estimator").value,
      k: Number($("#k").value),
      use_calibration: $("#use-calibration").checked,
    };
    try {
      const run = await api("/api/runs", { method: "POST", body });
      state.activeRunId = run.id;
      setRunningUI();
      say(msg, `run #${run.id} started`);
      await showRun(run.id, run.shape);
    } catch (err) {
      say(msg, err.message, true);
      setRunningUI();
    }
  });
  $("#stop").addEventListener("click", async () => {
    const id = state.activeRunId;
    if (id === null) return;
    $("#stop").disabled = true;
    say(msg, `stopping run #${id}…`);
    try {
      const run = await api(`/api/runs/${id}/stop`, { method: "POST" });
      say(msg, `run #${id} ${run.state}`);
    } catch (err) {
      say(msg, err.message, true);
    }
  });
}

// -- history, fits, CSV ---------------------------------------------------------------------------------------
async function loadHistory() {
  const msg = $("#history-message");
  let runs;
  try { runs = await api("/api/runs?limit=200"); } catch (err) { say(msg, err.message, true); return; }
  const body = $("#history tbody");
  body.replaceChildren();
  for (const r of runs) {
    const e = (r.figures && r.figures.errors) || {};
    const tr = body.insertRow();
    tr.dataset.runId = r.id;
    if (r.id === state.runId) tr.classList.add("selected");
    const cells = [
      `#${r.id}`, r.shape, null, r.reason, r.counters.points, fmt(e.max_error_mm, 3), fmt(e.rms_error_mm, 3),
      fmt(e.coverage_gap_mm, 2), fmt(r.figures ? r.figures.duration_s : null, 1), r.created_at.replace("T", " ").slice(0, 19),
    ];
    cells.forEach((text, i) => {
      const td = tr.insertCell();
      if (i === 2) {
        const span = document.createElement("span");
        span.className = `state ${r.state}`;
        span.textContent = r.state;
        td.appendChild(span);
      } else {
        td.textContent = String(text);
      }
      if (i === 3) td.className = "reason";
    });
    const actions = tr.insertCell();
    actions.className = "actions";
    const show = document.createElement("button");
    show.type = "button"; show.textContent = "Show";
    show.addEventListener("click", async () => { await showRun(r.id, r.shape); showTab("panel-live"); });
    const fit = document.createElement("button");
    fit.type = "button"; fit.textContent = "Fit"; fit.disabled = r.state === "running" || r.counters.points === 0;
    fit.addEventListener("click", () => fitRun(r));
    const csv = document.createElement("a");
    csv.href = `/api/runs/${r.id}/points?format=csv`; csv.textContent = "CSV"; csv.setAttribute("download", `run-${r.id}-contour.csv`);
    actions.append(show, fit, csv);
  }
  say(msg, runs.length ? "" : "no runs yet");
}

async function fitRun(run) {
  const msg = $("#history-message");
  const method = $("#fit-method").value, degree = Number($("#fit-degree").value);
  say(msg, `fitting run #${run.id} (${method}, degree ${degree})…`);
  try {
    let fit = await api(`/api/runs/${run.id}/fits`, { method: "POST", body: { method, degree } });
    while (fit.state === "queued" || fit.state === "running") {
      await new Promise((r) => setTimeout(r, 300));
      fit = await api(`/api/fits/${fit.id}`);
    }
    if (fit.state === "failed") { say(msg, `fit #${fit.id} failed: ${fit.error}`, true); return; }
    if (state.runId !== run.id) await showRun(run.id, run.shape);
    state.zeroSets = fit.zero_set_mm || [];
    const q = fit.quality || {};
    const rms = q.data_to_zero_set_rms_mm;
    state.fitLabel = `fit #${fit.id}: ${fit.method} degree ${fit.degree}` + (rms !== undefined ? `, RMS ${fmt(rms, 3)} mm` : "");
    say(msg, state.fitLabel);
    showTab("panel-live");
    requestDraw();
  } catch (err) {
    say(msg, err.message, true);
  }
}

// -- calibrations -------------------------------------------------------------------------------------------------
async function loadCalibrations() {
  const msg = $("#calibration-message");
  let cals;
  try { cals = await api("/api/calibrations"); } catch (err) { say(msg, err.message, true); return; }
  const body = $("#calibrations tbody");
  body.replaceChildren();
  for (const c of cals) {
    const tr = body.insertRow();
    const n = c.table ? c.table.force_g.length : 0;
    for (const text of [`#${c.id}`, c.source, c.state, c.reason, n, c.created_at.replace("T", " ").slice(0, 19)]) {
      tr.insertCell().textContent = String(text);
    }
  }
  const latest = cals.find((c) => c.state === "completed" && c.table);
  const el = $("#plot-calibration");
  if (latest) drawPlot(el, latest.table.force_g, latest.table.delta_mm, "#bf3989", "δ mm");
  else drawPlot(el, [], [], "#bf3989", "δ mm");
  say(msg, cals.length ? "" : "no calibration yet: runs are uncalibrated");
}

function setupCalibration() {
  $("#calibrate").addEventListener("click", async () => {
    const msg = $("#calibration-message");
    say(msg, "calibrating…");
    try {
      const c = await api("/api/calibrations", { method: "POST", body: {} });
      say(msg, `calibration #${c.id} ${c.state}`);
      loadCalibrations();
    } catch (err) {
      say(msg, err.message, true);
    }
  });
}

// shared with the other panels' scripts (static/localize.js)
window.touchtrace.util = { $, api, say, fmt, wsUrl };

// -- start --------------------------------------------------------------------------------------------------------------
setupTabs();
setupPanZoom();
setupForm();
setupCalibration();
$("#refresh-history").addEventListener("click", loadHistory);
loadForm().catch((err) => say($("#run-message"), `cannot load shapes: ${err.message}`, true));
connectEvents();
requestDraw();
