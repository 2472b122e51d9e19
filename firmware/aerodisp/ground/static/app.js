// aerodisp ground: live view. State from /api/state once (and after each reconnect), then every
// decoded item pushed over /api/events (SSE). Plots are drawn by hand on canvases: no libraries,
// the field laptop is offline.
// Everything that came over the air (event texts, target names, values) goes into the page as
// text (textContent), never parsed as markup.
"use strict";

const SEV = ["EMERG", "ALERT", "CRIT", "ERROR", "WARN", "NOTICE", "INFO", "DEBUG"];
const LOCK_COLOUR = { locked: "green", coasting: "amber", lost: "red" };
const AXES = ["x", "y", "z"];
const AXIS_COLOUR = ["#4aa3ff", "#f5a524", "#c678dd"];
const MAX_EVENTS = 200;
const RADIO_STALE_S = 3;
// handed out with this page load; POST /api/record is refused without it (a foreign page has none)
const PAGE_TOKEN = (document.querySelector('meta[name="aerodisp-page-token"]') || {}).content || "";

const view = {
  history: {},         // name -> [[t_s, x, y, z], ...] on the ground's clock
  historyS: 60,
  clockOffsetS: 0,     // ground clock (s) minus performance.now() / 1000
  lastSummaryS: null,  // ground clock of the newest summary
  capture: null,       // the camera's last CAMERA_CAPTURE_STATUS {t_s, recording, recording_time_s}
  healthRec: null,     // the payload health's recording flag {t_s, recording}
  eventKeys: new Set(),
  pushed: 0,           // summaries received over SSE
};

const $ = (id) => document.getElementById(id);
const nowS = () => performance.now() / 1000 + view.clockOffsetS;
const fmt = (v, prec = 2) => (v === null || v === undefined ? "-" : Number(v).toFixed(prec));

function setText(id, text, cls) {
  const e = $(id);
  if (!e) return;
  e.textContent = text;
  if (cls !== undefined) e.className = cls;
}

// ------------------------------------------------------------------------------------ targets
function ensureRow(name) {
  const id = "target-" + name;
  let tr = $(id);
  if (tr) return tr;
  const none = $("no-targets");
  if (none) none.remove();
  tr = document.createElement("tr");
  tr.id = id;
  const add = (cls, suffix, text) => {
    const td = document.createElement("td");
    td.className = cls;
    if (suffix) td.id = id + "-" + suffix;
    td.textContent = text;
    tr.appendChild(td);
    return td;
  };
  add("name", "name", name);
  const lockTd = add("", null, "");
  const pill = document.createElement("span");
  pill.id = id + "-lock";
  pill.className = "pill grey";
  lockTd.appendChild(pill);
  for (const group of ["l", "r", "f"]) for (const a of AXES) add("num", group + a, "-");
  const plotTd = add("plot", null, "");
  const c = document.createElement("canvas");
  c.id = id + "-plot";
  c.width = 260;
  c.height = 44;
  plotTd.appendChild(c);
  $("target-rows").appendChild(tr);
  return tr;
}

function renderTarget(t) {
  const id = "target-" + t.name;
  ensureRow(t.name);
  setText(id + "-lock", t.lock, "pill " + (LOCK_COLOUR[t.lock] || "grey"));
  AXES.forEach((a, i) => {
    setText(id + "-l" + a, fmt(t.latest_mm[i]));
    setText(id + "-r" + a, fmt(t.rms_mm[i]));
    setText(id + "-f" + a, fmt(t.dominant_hz[i]));
  });
}

function drawPlot(name) {
  const c = $("target-" + name + "-plot");
  const pts = view.history[name];
  if (!c || !pts) return;
  const g = c.getContext("2d");
  const w = c.width, h = c.height, t1 = nowS(), t0 = t1 - view.historyS;
  g.clearRect(0, 0, w, h);
  const shown = pts.filter((p) => p[0] >= t0);
  // each axis about its own mean, on one common scale: the shape and relative size of the motion
  const means = AXES.map((_, i) => {
    const v = shown.map((p) => p[i + 1]).filter((x) => x !== null);
    return v.length ? v.reduce((s, x) => s + x, 0) / v.length : 0;
  });
  let span = 0;
  for (const p of shown) for (let i = 0; i < 3; i++) if (p[i + 1] !== null) span = Math.max(span, Math.abs(p[i + 1] - means[i]));
  span = Math.max(span, 0.05);
  g.strokeStyle = "#2b3440";
  g.beginPath(); g.moveTo(0, h / 2); g.lineTo(w, h / 2); g.stroke();
  const X = (t) => ((t - t0) / view.historyS) * w;
  const Y = (v) => h / 2 - (v / span) * (h / 2 - 3);
  for (let i = 0; i < 3; i++) {
    g.strokeStyle = AXIS_COLOUR[i];
    g.lineWidth = 1.3;
    g.beginPath();
    let pen = false;
    for (const p of shown) {
      const v = p[i + 1];
      if (v === null) { pen = false; continue; }
      if (pen) g.lineTo(X(p[0]), Y(v - means[i])); else g.moveTo(X(p[0]), Y(v - means[i]));
      pen = true;
    }
    g.stroke();
  }
  g.fillStyle = "#8794a3";
  g.font = "10px system-ui, sans-serif";
  g.fillText("\u00b1" + span.toFixed(span < 1 ? 2 : 1) + " mm", 3, 11);
}

function drawPlots() {
  for (const name of Object.keys(view.history)) drawPlot(name);
}

// ------------------------------------------------------------------------------------ health
function renderHealth(h) {
  if (!h) return;
  setText("h-fps", fmt(h.camera_fps, 1), "v " + (h.camera_fps > 0 ? "good" : "bad"));
  setText("h-drops", String(h.drops), "v " + (h.drops > 0 ? "warn" : ""));
  setText("h-latency", fmt(h.latency_ms, 1));
  setText("h-link", h.link_state, "v " + (h.link_state === "up" ? "good" : h.link_state === "down" ? "bad" : "warn"));
  setText("h-sync", h.sync_uncertainty_ns === null ? "-" : (h.sync_uncertainty_ns / 1000).toFixed(0));
  setText("h-free", h.storage_free_bytes === null ? "-" : (h.storage_free_bytes / 2 ** 30).toFixed(1));
  setText("h-locked", h.targets_locked + "/" + h.targets_total,
    "v " + (h.targets_locked === h.targets_total ? "good" : "warn"));
}

// Recording: the newest word of the payload's health (2 Hz) or the camera's CAMERA_CAPTURE_STATUS;
// the segment's age only from the camera, counted on locally between its reports.
function setCapture(cap) {
  if (cap) view.capture = cap;
  renderRecording();
}

function renderRecording() {
  const cap = view.capture, hr = view.healthRec;
  if (!cap && !hr) return;
  const rec = cap && (!hr || cap.t_s >= hr.t_s) ? cap.recording : hr.recording;
  setText("h-rec", rec ? "REC" : "idle", "v " + (rec ? "on" : "off"));
  let text = "";
  if (rec && cap && cap.recording) {
    const s = Math.max(0, Math.floor(cap.recording_time_s + (nowS() - cap.t_s)));
    text = Math.floor(s / 60) + ":" + String(s % 60).padStart(2, "0");
  }
  setText("h-rectime", text);
}

function renderSummary(s) {
  // it was received just now: re-anchor the page's clock to the ground's (no drift, no skew)
  view.clockOffsetS = s.t_rx_s - performance.now() / 1000;
  view.lastSummaryS = s.t_rx_s;
  renderHealth(s.health);
  if (s.health) view.healthRec = { recording: s.health.recording, t_s: s.t_rx_s };
  renderRecording();
  for (const t of s.targets) {
    renderTarget(t);
    const h = view.history[t.name] || (view.history[t.name] = []);
    h.push([s.t_rx_s, ...t.latest_mm]);
    while (h.length && h[0][0] < s.t_rx_s - view.historyS) h.shift();
  }
  setText("window", "window " + fmt(s.window_s, 0) + " s; payload clock " + fmt(s.t_mono_ns / 1e9, 1) + " s");
}

function renderRadio() {
  const age = view.lastSummaryS === null ? null : nowS() - view.lastSummaryS;
  if (age === null) { setText("h-radio", "waiting", "v warn"); return; }
  setText("h-radio", age < RADIO_STALE_S ? "up" : "stale " + age.toFixed(0) + " s", "v " + (age < RADIO_STALE_S ? "good" : "bad"));
  setText("age", "last summary " + age.toFixed(1) + " s ago");
}

// ------------------------------------------------------------------------------------ events
function addEvent(ev) {
  const key = ev.t_s + "|" + ev.source + "|" + ev.text;
  if (view.eventKeys.has(key)) return;  // the snapshot after a reconnect repeats some
  view.eventKeys.add(key);
  const li = document.createElement("li");
  const sev = SEV[ev.severity] || String(ev.severity);
  li.className = "sev-" + ev.severity;
  const span = (cls, text) => {
    const e = document.createElement("span");
    e.className = cls;
    e.textContent = text;
    li.appendChild(e);
  };
  // the ground's local time of day when it arrived
  span("t", new Date(Date.now() - (nowS() - ev.t_s) * 1000).toTimeString().slice(0, 8));
  span("sev", sev);
  span("src dim", ev.source);
  li.appendChild(document.createTextNode(" "));
  span("txt", ev.text);
  const ol = $("events");
  ol.insertBefore(li, ol.firstChild);
  while (ol.children.length > MAX_EVENTS) ol.removeChild(ol.lastChild);
}

function showRecordResult(r) {
  if (!r) return;
  const good = r.result === "ACCEPTED";
  const txt = r.action + ": " + r.result + (r.elapsed_ms !== undefined ? " (" + r.elapsed_ms + " ms)" : "")
    + (r.error ? " \u2014 " + r.error : "");
  setText("record-result", txt, "res " + (good ? "good" : "bad"));
}

function showCamera(cam) {
  if (cam) setText("camera", "camera " + cam.system_id + "/" + cam.component_id, "");
}

// ------------------------------------------------------------------------------------ wiring
function applyState(st) {
  view.clockOffsetS = st.now_s - performance.now() / 1000;
  view.historyS = st.history_s || 60;
  showCamera(st.camera);
  if (st.summary) {
    for (const t of st.summary.targets) ensureRow(t.name);
    view.history = st.history;  // the server's history includes this summary
    renderHealth(st.summary.health);
    for (const t of st.summary.targets) renderTarget(t);
    view.lastSummaryS = st.summary.t_rx_s;
    setText("window", "window " + fmt(st.summary.window_s, 0) + " s");
  }
  if (st.summary && st.summary.health) view.healthRec = { recording: st.summary.health.recording, t_s: st.summary.t_rx_s };
  setCapture(st.capture);
  for (const ev of st.events) addEvent(ev);
  showRecordResult(st.record_result);
  renderRadio();
  drawPlots();
}

// an answer that is not 2xx (e.g. 401: the login was forgotten) as an Error with the server's reason
function jsonOrThrow(r) {
  return r.json().catch(() => ({ error: r.status + " " + r.statusText })).then((body) => {
    if (!r.ok && body.result === undefined) throw new Error(body.error || String(r.status));
    return body;
  });
}

function loadState() {
  return fetch("/api/state", { cache: "no-store" }).then(jsonOrThrow)
    .then((st) => { applyState(st); return st.event_id; })
    .catch((e) => { setText("conn", "no server: " + e.message, "pill red"); return null; });
}

// The server ends each stream after a while and EventSource reconnects with Last-Event-ID, so the
// server replays what was missed; `resync` means it could not (restarted, or we were away too long).
function connect(afterId) {
  const es = new EventSource("/api/events" + (afterId === null ? "" : "?after=" + afterId));
  let failures = 0;  // errors since the stream was last open: one is the server renewing the stream
  es.onopen = () => { failures = 0; setText("conn", "live", "pill green"); };
  es.onerror = () => {
    failures += 1;
    if (es.readyState === EventSource.CLOSED) setText("conn", "server lost", "pill red");
    else if (failures >= 2) setText("conn", "reconnecting", "pill amber");
  };
  const on = (kind, fn) => es.addEventListener(kind, (m) => fn(JSON.parse(m.data)));
  on("resync", () => loadState());
  on("summary", (s) => {
    view.pushed += 1;
    setText("pushed", view.pushed + " pushed");
    renderSummary(s); drawPlots(); renderRadio();
  });
  on("event", addEvent);
  on("camera", showCamera);
  on("capture", setCapture);
  on("record", showRecordResult);
}

function record(action) {
  const buttons = [$("btn-start"), $("btn-stop")];
  buttons.forEach((b) => (b.disabled = true));
  setText("record-result", action + ": waiting for the camera\u2026", "dim");
  fetch("/api/record", { method: "POST",
    headers: { "Content-Type": "application/json", "X-Aerodisp-Page-Token": PAGE_TOKEN },
    body: JSON.stringify({ action }) })
    .then(jsonOrThrow)
    .then(showRecordResult)
    .catch((e) => setText("record-result", action + ": " + e.message, "res bad"))
    .finally(() => buttons.forEach((b) => (b.disabled = false)));
}

$("btn-start").addEventListener("click", () => record("start"));
$("btn-stop").addEventListener("click", () => record("stop"));
setInterval(() => { renderRadio(); renderRecording(); drawPlots(); }, 1000);
loadState().then(connect);
