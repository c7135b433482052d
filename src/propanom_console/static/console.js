// propanom console: the page. Read-only: it opens one WebSocket, takes the snapshot and the
// deltas the server sends (rows by position, see propanom_console/model.py), keeps the run in
// typed arrays and draws small canvas charts. Nothing is ever sent back.
"use strict";

const SHORT = {
  tower_pressure: "P tower", tower_temperature: "T tower", bottle_pressure: "P bottle",
  bottle_temperature: "T bottle", ullage_pressure: "P ullage", ullage_temperature: "T ullage",
  lox_level: "LO2 level",
};
const COLORS = ["#4fc3f7", "#ffb74d", "#81c784", "#f06292", "#ba68c8", "#fff176", "#4dd0e1"];
const PHASE_FILL = ["rgba(79,195,247,0.07)", "rgba(255,183,77,0.12)", "rgba(240,98,146,0.12)"];
const EVENT_COLORS = ["#7ee2a0", "#ff9a9a", "#f2c46d", "#f2c46d", "#ffffff", "#9aa9b8",
  "#ffffff", "#9aa9b8"];
// Charts redraw at most ~7 times a second, twice a second while samples come faster than a
// few per message (a graph running far faster than real time); the banner at once.
const MIN_RENDER_MS = 150;
const FAST_RENDER_MS = 500;
let fast = false;

// What tests and the bench read back (window.__propanom).
const probe = {
  connected: false, messages: 0, samples: 0, lastSample: -1, runId: "", stateName: "", reason: "",
  renders: 0, latency: [], receiveLatency: [], snapshots: 0,
};
window.__propanom = probe;

let R = null;          // the current run
let follow = true;     // the cursor follows the latest sample
let cursor = -1;
let renderPending = false;
let lastRender = 0;
let pendingStamps = [];
let lastStatus = null;

function newRun(meta, serial) {
  const n = Math.max(meta.n_samples || 1, 1);
  const nch = (meta.channel_names || []).length || 7;
  const K = (meta.class_names || []).length || 25;
  const V = (meta.valve_names || []).length || 5;
  return {
    meta, serial, cap: 0, nch, K, V, samples: 0, last: -1, maxProb: new Float32Array(K),
    log: [], arrays: {}, grow(i) { if (i >= this.cap) allocate(this, Math.max(i + 1, this.cap * 2, n)); },
    hasDetection: false, hasClasses: false, hasState: false, hasValves: false,
  };
}

function allocate(run, cap) {
  const nan = (len) => { const a = new Float64Array(len); a.fill(NaN); return a; };
  const spec = {
    elapsed: () => nan(cap), stamp: () => nan(cap), fovr: () => nan(cap),
    anom: () => new Uint8Array(cap), pred: () => new Int16Array(cap).fill(-1),
    conf: () => nan(cap), probs: () => new Float32Array(cap * run.K).fill(NaN),
    state: () => new Int16Array(cap).fill(-99), alarm: () => new Uint8Array(cap),
    afrac: () => nan(cap), firstAlarm: () => nan(cap), firstClass: () => new Int16Array(cap),
    firstReport: () => nan(cap), sconf: () => nan(cap), sname: () => new Array(cap).fill(""),
    sreason: () => new Array(cap).fill(""),
    vcmd: () => new Int32Array(cap).fill(-1), vlock: () => new Uint8Array(cap),
    vopen: () => new Int32Array(cap).fill(-1), vclosed: () => new Int32Array(cap).fill(-1),
    vpos: () => new Float32Array(cap * run.V).fill(NaN),
  };
  for (let j = 0; j < run.nch; j++) { spec["s" + j] = () => nan(cap); spec["c" + j] = () => nan(cap); }
  const old = run.arrays;
  const fresh = {};
  for (const [key, make] of Object.entries(spec)) {
    fresh[key] = make();
    if (!old[key]) continue;
    const keep = Math.min(old[key].length, fresh[key].length);
    if (Array.isArray(fresh[key])) for (let q = 0; q < keep; q++) fresh[key][q] = old[key][q];
    else fresh[key].set(old[key].subarray(0, keep));
  }
  run.arrays = fresh;
  run.cap = cap;
  run.events = run.events || [];
}

function num(v) { return v === null || v === undefined ? NaN : v; }

function takeRows(streams) {
  const A = () => R.arrays;
  for (const row of streams.sensors || []) {
    const i = row[0];
    R.grow(i);
    const a = A();
    a.elapsed[i] = num(row[1]);
    a.stamp[i] = num(row[2]);
    for (let j = 0; j < R.nch; j++) a["s" + j][i] = num(row[3 + j]);
    R.samples += 1;
    if (i > R.last) R.last = i;
    pendingStamps.push(num(row[2]));
  }
  for (const row of streams.detection || []) {
    const i = row[0];
    R.grow(i);
    const a = A();
    a.fovr[i] = num(row[1]);
    a.anom[i] = row[2] ? 1 : 0;
    for (let j = 0; j < R.nch; j++) a["c" + j][i] = num(row[3 + j]);
    R.hasDetection = true;
  }
  for (const row of streams.classification || []) {
    const i = row[0];
    R.grow(i);
    const a = A();
    a.pred[i] = row[1];
    a.conf[i] = num(row[2]);
    for (let k = 0; k < R.K; k++) {
      const p = num(row[3 + k]);
      a.probs[i * R.K + k] = p;
      if (p > R.maxProb[k]) R.maxProb[k] = p;
    }
    R.hasClasses = true;
  }
  for (const row of streams.state || []) {
    const i = row[0];
    R.grow(i);
    const a = A();
    a.state[i] = row[1];
    a.alarm[i] = row[2] ? 1 : 0;
    a.afrac[i] = num(row[3]);
    a.firstAlarm[i] = num(row[4]);
    a.firstClass[i] = row[5] === null ? 0 : row[5];
    a.firstReport[i] = num(row[6]);
    a.sconf[i] = num(row[7]);
    a.sname[i] = row[8] || "";
    a.sreason[i] = row[9] || "";
    R.hasState = true;
  }
  for (const row of streams.valves || []) {
    const i = row[0];
    R.grow(i);
    const a = A();
    a.vcmd[i] = row[1];
    a.vlock[i] = row[2];
    a.vopen[i] = row[3];
    a.vclosed[i] = row[4];
    const pos = row[5] || [];
    for (let v = 0; v < Math.min(R.V, pos.length); v++) a.vpos[i * R.V + v] = num(pos[v]);
    for (const e of row[6] || []) R.events.push(e);
    R.hasValves = true;
  }
  for (const row of streams.log || []) R.log.push(row);
}

// -- what the operator reads ----------------------------------------------------------------
function className(id) {
  const names = (R && R.meta.class_names) || [];
  if (id < 0) return "unknown anomaly";
  return names[id] || ("class " + id);
}

function fmtTime(t) { return Number.isFinite(t) ? t.toFixed(1) + " s" : "—"; }

function lastWith(arr, i, missing) {
  for (let k = Math.min(i, arr.length - 1); k >= 0 && k > i - 400; k--) {
    if (!(arr[k] === missing || Number.isNaN(arr[k]))) return k;
  }
  return -1;
}

function banner() {
  const el = document.getElementById("banner");
  const stateEl = document.getElementById("state");
  if (!R || R.last < 0) return;
  const a = R.arrays;
  const i = cursor < 0 ? R.last : cursor;
  let kind = "nominal", text = "NOMINAL";
  let firstAlarm = NaN, firstReport = NaN, firstClass = 0, conf = NaN, reason = "";
  const k = R.hasState ? lastWith(a.state, i, -99) : -1;
  if (k >= 0) {
    const s = a.state[k];
    firstAlarm = a.firstAlarm[k]; firstReport = a.firstReport[k]; firstClass = a.firstClass[k];
    conf = a.sconf[k];
    reason = a.sreason[k];
    if (s > 0) { kind = "class"; text = "ANOMALY: " + className(s); }
    else if (s === -2) { kind = "fault"; text = "SENSOR FAULT: " + a.sname[k]; }
    else if (s === -3) { kind = "fault"; text = a.sname[k].toUpperCase(); }
    else if (s < 0) { kind = "unknown"; text = "UNKNOWN ANOMALY"; }
  } else if (R.hasDetection) {
    const d = lastWith(a.fovr, i, NaN);
    let first = -1;
    for (let q = 0; q <= i; q++) if (a.anom[q]) { first = q; break; }
    if (first >= 0) { kind = "unknown"; text = "DETECTOR ALARM (no monitor)"; firstAlarm = timeOf(first); }
    else text = "NOMINAL (detector; no monitor)";
    if (d < 0) text = "NOMINAL (no detector output yet)";
  }
  const faulty = [];
  for (let j = 0; j < R.nch; j++) if (Number.isNaN(a["s" + j][i]) && Number.isFinite(a.elapsed[i])) faulty.push(channelName(j));
  if (faulty.length && !R.hasState && kind !== "class") { kind = "fault"; text = "SENSOR FAULT: " + faulty.join(", "); }
  el.className = "state-" + kind;
  stateEl.textContent = text;
  probe.stateName = text;
  document.getElementById("first-alarm").textContent = fmtTime(firstAlarm);
  document.getElementById("first-report").textContent =
    firstClass > 0 ? className(firstClass) + " at " + fmtTime(firstReport) : "—";
  document.getElementById("confidence").textContent = Number.isFinite(conf) ? conf.toFixed(2) : "—";
  document.getElementById("reason").textContent = reason || "—";
  probe.reason = reason;
}

function channelName(j) {
  const names = R.meta.sensor_channels || R.meta.channel_names || [];
  return SHORT[names[j]] || names[j] || ("channel " + j);
}

function timeOf(i) {
  const e = R.arrays.elapsed[i];
  return Number.isFinite(e) ? e : i * (R.meta.sample_period || 1);
}

function runbar(status) {
  const m = R ? R.meta : null;
  if (m) {
    document.getElementById("run-id").textContent = m.trial_id;
    const cls = m.class_id === 255 ? "" : "injected: " + (m.class_id === 0 ? "nominal" : m.class_name) +
      (m.anomaly_start !== null && m.class_id !== 0 ? " from " + fmtTime(m.anomaly_start) : "");
    document.getElementById("run-class").textContent = cls;
    document.getElementById("sample").textContent = (R.last + 1) + " / " + m.n_samples;
    document.getElementById("samples").textContent = String(R.samples);
  }
  if (status) {
    // Samples a per-sample stream lacks behind its latest one (a gap, a node restarted).
    const lost = Object.entries(status.missing || {}).filter(([, n]) => n > 0)
      .map(([s, n]) => n + " " + s);
    document.getElementById("missing").textContent = lost.length ? "missing " + lost.join(", ") : "";
    const hz = m && m.sample_period > 0 ? (1 / m.sample_period).toFixed(2) + " Hz" : "—";
    const got = status.samples_per_s;
    document.getElementById("rate").textContent =
      hz + (got !== null && got !== undefined ? " (" + got.toFixed(1) + " samples/s)" : "");
    const rtf = status.real_time_factor;
    document.getElementById("rtf").textContent =
      rtf !== null && rtf !== undefined ? rtf.toFixed(rtf >= 10 ? 0 : 2) + "x" : "—";
    // The monitor node's "vehicle" value: strokes off its reference (not the twin it was built
    // on), said in the banner until the monitor is commissioned on this vehicle.
    const vehicle = (status.health || []).map((h) => (h.values || {}).vehicle).find((v) => v);
    const vel = document.getElementById("vehicle");
    vel.hidden = !vehicle;
    vel.textContent = vehicle ? "NOT THE MONITOR'S VEHICLE: " + vehicle : "";
    const box = document.getElementById("health");
    const key = JSON.stringify((status.health || []).map((h) => [h.name, h.level, h.age_s > 5, h.message]));
    if (box.dataset.key === key) return;
    box.dataset.key = key;
    box.textContent = "";
    for (const h of status.health || []) {
      const pill = document.createElement("span");
      const stale = h.age_s > 5;
      const level = stale ? 3 : h.level;
      pill.className = "pill l" + Math.min(level, 3);
      pill.textContent = h.name.split(":")[0].replace("propanom_", "") +
        (stale ? " stale" : level ? " " + ["OK", "WARN", "ERROR", "STALE"][level] : "");
      pill.title = h.name + ": " + h.message;
      box.appendChild(pill);
    }
  }
}

function renderLog() {
  const ol = document.getElementById("log");
  if (!R) return;
  if (ol.childElementCount === R.log.length) return;
  ol.textContent = "";
  for (const row of R.log.slice(-200).reverse()) {
    const li = document.createElement("li");
    li.className = "l" + row[2];
    const t = document.createElement("span");
    t.className = "t";
    t.textContent = (row[0] === null ? "—" : row[0].toFixed(1) + " s") + " #" + row[1];
    li.appendChild(t);
    li.appendChild(document.createTextNode(row[3]));
    ol.appendChild(li);
  }
}

// -- charts ---------------------------------------------------------------------------------
function surface(id) {
  const c = document.getElementById(id);
  const dpr = window.devicePixelRatio || 1;
  const w = Math.max(c.clientWidth, 50), h = Math.max(c.clientHeight, 40);
  if (c.width !== Math.round(w * dpr) || c.height !== Math.round(h * dpr)) {
    c.width = Math.round(w * dpr); c.height = Math.round(h * dpr);
  }
  const ctx = c.getContext("2d");
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  ctx.clearRect(0, 0, w, h);
  ctx.font = "12px DejaVu Sans, Arial, sans-serif";
  return { ctx, w, h };
}

const PAD = { l: 70, r: 10, t: 4, b: 16 };

function duration() {
  const m = R.meta;
  let d = (m.n_samples || 1) * (m.sample_period || 1);
  if (R.last >= 0 && Number.isFinite(R.arrays.elapsed[R.last])) d = Math.max(d, R.arrays.elapsed[R.last]);
  return d > 0 ? d : 1;
}

function timeAxis(ctx, w, h, x) {
  ctx.fillStyle = "#8b98a5";
  ctx.strokeStyle = "#2a3441";
  const d = duration();
  const step = d > 600 ? 200 : d > 120 ? 50 : d > 30 ? 10 : 1;
  for (let t = 0; t <= d; t += step) {
    const px = x(t);
    ctx.beginPath(); ctx.moveTo(px, PAD.t); ctx.lineTo(px, h - PAD.b); ctx.stroke();
    ctx.fillText(String(t), px - 8, h - 3);
  }
}

function phases(ctx, h, x, labels) {
  (R.meta.phases || []).forEach((p, k) => {
    ctx.fillStyle = PHASE_FILL[k % PHASE_FILL.length];
    const x0 = x(p[1]), x1 = x(p[2]);
    ctx.fillRect(x0, PAD.t, x1 - x0, h - PAD.t - PAD.b);
    if (labels && ctx.measureText(p[0]).width < x1 - x0 - 6) {
      ctx.fillStyle = "#8b98a5"; ctx.fillText(p[0], x0 + 3, PAD.t + 11);
    }
  });
  const m = R.meta;
  if (m.anomaly_start !== null && m.class_id > 0 && m.class_id !== 255) {
    ctx.strokeStyle = "rgba(255,255,255,0.35)"; ctx.setLineDash([4, 4]);
    const px = x(m.anomaly_start);
    ctx.beginPath(); ctx.moveTo(px, PAD.t); ctx.lineTo(px, h - PAD.b); ctx.stroke();
    ctx.setLineDash([]);
  }
}

function cursorLine(ctx, h, x) {
  if (follow || cursor < 0) return;
  ctx.strokeStyle = "#ffffff"; ctx.lineWidth = 1;
  const px = x(timeOf(cursor));
  ctx.beginPath(); ctx.moveTo(px, PAD.t); ctx.lineTo(px, h - PAD.b); ctx.stroke();
}

function line(ctx, x, y, n, value, color, width) {
  // One vertical stroke per pixel column where samples crowd (min to max of the column),
  // so a redraw costs the chart's width, not the run's length.
  ctx.strokeStyle = color; ctx.lineWidth = width || 1.3;
  ctx.beginPath();
  let pen = false, col = NaN, lo = 0, hi = 0, last = 0;
  const flush = () => {
    if (!Number.isFinite(col)) return;
    if (pen) ctx.lineTo(col, lo); else { ctx.moveTo(col, lo); pen = true; }
    if (hi !== lo) ctx.lineTo(col, hi);
    ctx.lineTo(col, last);
  };
  for (let i = 0; i < n; i++) {
    const v = value(i);
    if (!Number.isFinite(v)) { flush(); col = NaN; pen = false; continue; }
    const px = Math.round(x(timeOf(i))), py = y(v);
    if (px !== col) { flush(); col = px; lo = hi = last = py; continue; }
    if (py < lo) lo = py;
    if (py > hi) hi = py;
    last = py;
  }
  flush();
  ctx.stroke();
}

function engineering(j, v) {
  const unit = (R.meta.channel_units || [])[j] || "";
  if (unit === "Pa") return [v / 1e6, "MPa"];
  return [v, unit];
}

function drawSensors() {
  const { ctx, w, h } = surface("c-sensors");
  const n = R.last + 1;
  const x = (t) => PAD.l + (t / duration()) * (w - PAD.l - PAD.r);
  phases(ctx, h, x, true);
  timeAxis(ctx, w, h, x);
  const strip = (h - PAD.t - PAD.b) / R.nch;
  const i = cursor < 0 ? R.last : cursor;
  for (let j = 0; j < R.nch; j++) {
    const arr = R.arrays["s" + j];
    let lo = Infinity, hi = -Infinity;
    for (let k = 0; k < n; k++) { const v = arr[k]; if (v < lo) lo = v; if (v > hi) hi = v; }
    if (!(hi > lo)) { lo = (lo === Infinity ? 0 : lo) - 1; hi = lo + 2; }
    const top = PAD.t + j * strip + 14, bottom = PAD.t + (j + 1) * strip - 3;
    const y = (v) => bottom - ((v - lo) / (hi - lo)) * (bottom - top);
    ctx.strokeStyle = "#2a3441";
    ctx.beginPath(); ctx.moveTo(PAD.l, bottom + 2); ctx.lineTo(w - PAD.r, bottom + 2); ctx.stroke();
    line(ctx, x, y, n, (k) => arr[k], COLORS[j % COLORS.length], 1.5);
    const [val, unit] = engineering(j, arr[i]);
    ctx.fillStyle = COLORS[j % COLORS.length];
    ctx.font = "bold 13px DejaVu Sans, Arial, sans-serif";
    ctx.fillText(channelName(j), 4, top + 2);
    ctx.font = "12px DejaVu Sans, Arial, sans-serif";
    ctx.fillStyle = "#e6edf3";
    ctx.fillText(Number.isFinite(val) ? val.toPrecision(5) + " " + unit : "no reading", 4, top + 17);
    ctx.fillStyle = "#8b98a5";
    const [elo] = engineering(j, lo), [ehi] = engineering(j, hi);
    ctx.fillText(elo.toPrecision(4) + " .. " + ehi.toPrecision(4), 4, top + 31);
  }
  cursorLine(ctx, h, x);
}

// The detector panels' headings: a monitor card's evidence, or the detector's F_ovr alone.
function headings(heading, monitor) {
  heading.dataset.kind = String(monitor);
  heading.innerHTML = monitor
    ? "Monitor alarm fraction <small>(what the state is made of: detector, valve and band checks; log scale; alarm level 1)</small>"
    : "Detector F<sub>ovr</sub> <small>(log scale; cutoff 1; alarmed samples red)</small>";
  document.getElementById("h-channels").innerHTML = monitor
    ? "Which sensor <small>(detector per channel over the alarm level, at the cursor)</small>"
    : "Which sensor <small>(per-channel fraction at the cursor)</small>";
}

function drawFovr() {
  const { ctx, w, h } = surface("c-fovr");
  const n = R.last + 1;
  const a = R.arrays;
  const x = (t) => PAD.l + (t / duration()) * (w - PAD.l - PAD.r);
  phases(ctx, h, x, false);
  timeAxis(ctx, w, h, x);
  let hi = 2;
  for (let k = 0; k < n; k++) if (a.fovr[k] > hi) hi = a.fovr[k];
  const lo = 0.05;
  const ly = (v) => Math.log10(Math.max(v, lo));
  const y = (v) => h - PAD.b - ((ly(v) - ly(lo)) / (ly(hi) - ly(lo))) * (h - PAD.t - PAD.b);
  ctx.fillStyle = "#8b98a5";
  for (const v of [0.1, 1, 10, 100, 1000]) if (v <= hi) ctx.fillText(String(v), 30, y(v) + 4);
  ctx.strokeStyle = "#d93636"; ctx.setLineDash([6, 3]);
  ctx.beginPath(); ctx.moveTo(PAD.l, y(1)); ctx.lineTo(w - PAD.r, y(1)); ctx.stroke();
  ctx.setLineDash([]);
  const monitor = R.meta.detection_kind === "monitor";
  const heading = document.getElementById("h-fovr");
  if (heading.dataset.kind !== String(monitor)) headings(heading, monitor);
  line(ctx, x, y, n, (k) => a.fovr[k], "#4fc3f7", 1.3);
  if (R.hasState && !monitor) line(ctx, x, y, n, (k) => a.afrac[k], "rgba(255,183,77,0.8)", 1);
  ctx.fillStyle = "#ff5252";
  for (let k = 0; k < n; k++) {
    if (a.anom[k]) ctx.fillRect(x(timeOf(k)) - 1, y(a.fovr[k]) - 1, 3, 3);
  }
  ctx.fillStyle = "#4fc3f7"; ctx.fillText(monitor ? "alarm fraction" : "F_ovr", PAD.l + 4, h - PAD.b - 4);
  if (R.hasState && !monitor) { ctx.fillStyle = "#ffb74d"; ctx.fillText("operator alarm fraction", PAD.l + 50, h - PAD.b - 4); }
  cursorLine(ctx, h, x);
}

function drawChannels() {
  const { ctx, w, h } = surface("c-channels");
  const a = R.arrays;
  const i = cursor < 0 ? R.last : cursor;
  const k = lastWith(a.fovr, i, NaN);
  const names = R.meta.detection_channels || R.meta.channel_names || [];
  const values = [];
  for (let j = 0; j < R.nch; j++) values.push(k >= 0 ? a["c" + j][k] : NaN);
  let hi = 2;
  for (const v of values) if (v > hi) hi = v;
  const left = 80, right = w - 60;
  const bar = (h - PAD.t - PAD.b) / Math.max(values.length, 1);
  const xv = (v) => left + (Math.min(v, hi) / hi) * (right - left);
  values.forEach((v, j) => {
    const y0 = PAD.t + j * bar;
    ctx.fillStyle = "#8b98a5";
    ctx.fillText(SHORT[names[j]] || names[j] || String(j), 4, y0 + bar * 0.65);
    if (Number.isFinite(v)) {
      ctx.fillStyle = v > 1 ? "#d93636" : "#3d7fb5";
      ctx.fillRect(left, y0 + 2, Math.max(xv(v) - left, 1), bar - 4);
      ctx.fillStyle = "#e6edf3";
      ctx.fillText(v.toFixed(2), Math.min(xv(v) + 4, right + 4), y0 + bar * 0.65);
    }
  });
  ctx.strokeStyle = "#ffffff"; ctx.setLineDash([4, 3]);
  ctx.beginPath(); ctx.moveTo(xv(1), PAD.t); ctx.lineTo(xv(1), h - PAD.b); ctx.stroke();
  ctx.setLineDash([]);
  ctx.fillStyle = "#8b98a5";
  const level = R.meta.detection_kind === "monitor" ? " (alarm level 1)" : " (cutoff 1)";
  ctx.fillText(k >= 0 ? "sample " + k + level : "no detector output yet", left, h - 3);
}

function drawClasses() {
  const { ctx, w, h } = surface("c-classes");
  const a = R.arrays;
  const n = R.last + 1;
  const x = (t) => PAD.l + (t / duration()) * (w - PAD.l - PAD.r);
  phases(ctx, h, x, false);
  timeAxis(ctx, w, h, x);
  const y = (v) => h - PAD.b - v * (h - PAD.t - PAD.b);
  ctx.fillStyle = "#8b98a5";
  for (const v of [0, 0.5, 1]) ctx.fillText(v.toFixed(1), 40, y(v) + 4);
  if (!R.hasClasses) { ctx.fillText("no classifier output", PAD.l + 8, PAD.t + 16); return; }
  const order = Array.from(R.maxProb.keys()).sort((p, q) => R.maxProb[q] - R.maxProb[p]).slice(0, 5);
  const i = cursor < 0 ? R.last : cursor;
  const k = lastWith(a.conf, i, NaN);
  order.forEach((c, r) => {
    const color = COLORS[r % COLORS.length];
    line(ctx, x, y, n, (q) => a.probs[q * R.K + c], color, 1.4);
    ctx.fillStyle = color;
    const p = k >= 0 ? a.probs[k * R.K + c] : NaN;
    ctx.fillText(className(c) + (Number.isFinite(p) ? " " + p.toFixed(2) : ""), PAD.l + 6, PAD.t + 14 + r * 14);
  });
  cursorLine(ctx, h, x);
}

function drawValves() {
  const { ctx, w, h } = surface("c-valves");
  const a = R.arrays;
  const n = R.last + 1;
  const x = (t) => PAD.l + (t / duration()) * (w - PAD.l - PAD.r);
  phases(ctx, h, x, false);
  timeAxis(ctx, w, h, x);
  const names = R.meta.valve_names || [];
  const row = (h - PAD.t - PAD.b) / Math.max(R.V, 1);
  const i = cursor < 0 ? R.last : cursor;
  for (let v = 0; v < R.V; v++) {
    const top = PAD.t + v * row + 2, bottom = PAD.t + (v + 1) * row - 2;
    ctx.fillStyle = "rgba(126,226,160,0.22)";
    let start = -1;
    for (let k = 0; k <= n; k++) {
      const on = k < n && a.vcmd[k] >= 0 && (a.vcmd[k] >> v) & 1;
      if (on && start < 0) start = k;
      if (!on && start >= 0) { ctx.fillRect(x(timeOf(start)), top, x(timeOf(k - 1)) - x(timeOf(start)) + 1, bottom - top); start = -1; }
    }
    const y = (p) => bottom - p * (bottom - top);
    line(ctx, x, y, n, (k) => a.vpos[k * R.V + v], "#e6edf3", 1.2);
    const open = a.vopen[i] >= 0 ? ((a.vopen[i] >> v) & 1 ? "open" : "") : "";
    const closed = a.vclosed[i] >= 0 ? ((a.vclosed[i] >> v) & 1 ? "closed" : "") : "";
    const sw = open || closed || (a.vopen[i] >= 0 ? "travel" : "");
    const cmd = a.vcmd[i] >= 0 ? ((a.vcmd[i] >> v) & 1 ? "cmd open" : "cmd closed") : "";
    ctx.fillStyle = "#e6edf3";
    ctx.fillText(names[v] || String(v), 4, top + Math.min(row * 0.5, 12));
    ctx.fillStyle = "#8b98a5";
    const detail = [cmd, sw && "sw " + sw].filter(Boolean).join(", ");
    if (row >= 30) ctx.fillText(detail, 4, top + 25);
    else ctx.fillText(detail, PAD.l + 4, top + Math.min(row * 0.5, 12));
  }
  for (const e of R.events) {
    const v = e[1], kind = e[2];
    if (v >= R.V) continue;
    const px = x(e[0]), top = PAD.t + v * row + 2;
    ctx.fillStyle = EVENT_COLORS[kind] || "#fff";
    ctx.fillRect(px - 1, top, 2, 6);
  }
  cursorLine(ctx, h, x);
}

function render() {
  renderPending = false;
  lastRender = performance.now();
  if (!R || R.last < 0) return;
  const timeline = document.getElementById("timeline");
  timeline.max = String(Math.max(R.last, 0));
  if (follow) timeline.value = String(R.last);
  if (fast) { banner(); runbar(lastStatus); }
  drawSensors();
  drawFovr();
  drawChannels();
  drawClasses();
  drawValves();
  renderLog();
  const now = Date.now() / 1000;
  for (const s of pendingStamps) if (Number.isFinite(s)) probe.latency.push(now - s);
  pendingStamps = [];
  if (probe.latency.length > 20000) probe.latency.splice(0, probe.latency.length - 20000);
  probe.renders += 1;
  document.body.dataset.renders = String(probe.renders);
  cursorInfo();
}

function cursorInfo() {
  const i = cursor < 0 ? R.last : cursor;
  document.getElementById("cursor-info").textContent =
    (follow ? "live: " : "cursor: ") + "sample " + i + ", t = " + fmtTime(timeOf(i));
}

function scheduleRender() {
  if (renderPending) return;
  renderPending = true;
  const wait = Math.max(0, (fast ? FAST_RENDER_MS : MIN_RENDER_MS) - (performance.now() - lastRender));
  setTimeout(() => requestAnimationFrame(render), wait);
}

// -- the connection ---------------------------------------------------------------------------
function onMessage(text) {
  const msg = JSON.parse(text);
  probe.messages += 1;
  if (msg.type === "hello" || msg.type === "idle") { if (msg.status) runbar(msg.status); return; }
  if (msg.type === "snapshot") {
    R = newRun(msg.meta, msg.serial);
    allocate(R, Math.max(msg.meta.n_samples || 1, 1));
    pendingStamps = [];
    probe.snapshots += 1;
    follow = true;
    cursor = -1;
  } else if (!R || msg.serial !== R.serial) {
    return;
  } else if (msg.meta) {
    R.meta = msg.meta;  // names learned from the streams (channels, classes, valves)
  }
  takeRows(msg.streams);
  fast = msg.type === "delta" && (msg.streams.sensors || []).length > 3;
  const now = Date.now() / 1000;
  for (const row of msg.streams.sensors || []) if (row[2] !== null) probe.receiveLatency.push(now - row[2]);
  if (probe.receiveLatency.length > 20000) probe.receiveLatency.splice(0, 10000);
  probe.samples = R.samples;
  probe.lastSample = R.last;
  probe.runId = R.meta.trial_id;
  if (follow) cursor = -1;
  lastStatus = msg.status || lastStatus;
  if (!fast) {  // at real time the banner and counters change at once; else with the charts
    document.getElementById("timeline").max = String(Math.max(R.last, 0));
    banner();
    runbar(lastStatus);
  }
  const rows = Object.values(msg.streams).some((r) => r.length);
  if (rows || msg.type === "snapshot" || msg.meta) scheduleRender();  // not for status alone
}

function connect() {
  const params = new URLSearchParams(location.search);
  const token = params.get("token");
  const scheme = location.protocol === "https:" ? "wss://" : "ws://";
  const url = scheme + location.host + "/ws" + (token ? "?token=" + encodeURIComponent(token) : "");
  const ws = new WebSocket(url);
  const conn = document.getElementById("connection");
  ws.onopen = () => { probe.connected = true; conn.textContent = "live"; conn.className = "good"; };
  ws.onmessage = (ev) => onMessage(ev.data);
  ws.onclose = () => {
    probe.connected = false;
    conn.textContent = "disconnected: retrying"; conn.className = "bad";
    setTimeout(connect, 1000);
  };
}

function setCursor(i) {
  if (!R) return;
  follow = i >= R.last;
  cursor = follow ? -1 : i;
  document.getElementById("live").className = follow ? "on" : "";
  banner();
  scheduleRender();
}

window.addEventListener("DOMContentLoaded", () => {
  const timeline = document.getElementById("timeline");
  timeline.addEventListener("input", () => setCursor(Number(timeline.value)));
  document.getElementById("live").addEventListener("click", () => { if (R) setCursor(R.last); });
  document.getElementById("live").className = "on";
  window.addEventListener("resize", scheduleRender);
  connect();
});
