// The operator page: JSON-RPC 2.0 over the daemon's WebSocket bridge (/rpc), no framework.
// The daemon decides this page's role at the handshake and says so in a "session" notification;
// the status poll (every 500 ms) doubles as the lease's heartbeat while this page holds the motion.
"use strict";

const $ = (id) => document.getElementById(id);
const POLL_MS = 500;
const CALL_TIMEOUT_MS = 5000;
const TRACK_MAX = 20000;
const RANK = { none: 0, viewer: 1, operator: 2, maintainer: 3 };
const LEASE_HELD = -32008;
const STALE_MS = 3000;  // no status for this long (six polls): what the page shows is no longer the robot's

const page = {
  ws: null, nextId: 1, pending: new Map(), role: "none", why: "", status: null, missions: [],
  selected: null, track: [], trackSpan: 0, lastPose: null, pollTimer: null, lastError: "", retryAction: null,
  // the mission's figures as last seen while it ran: kept once it has stopped (the daemon forgets them)
  run: null, statusAt: 0, stale: true,
};

// ---- the token: from the URL's #token= once (never sent in a request line), then kept -------------
function takeToken() {
  const m = location.hash.match(/token=([^&]+)/);
  if (m) {
    localStorage.setItem("idrive.token", decodeURIComponent(m[1]));
    history.replaceState(null, "", location.pathname);
  }
  return localStorage.getItem("idrive.token");
}
let token = takeToken();

function rpcUrl() {
  const scheme = location.protocol === "https:" ? "wss://" : "ws://";
  return scheme + location.host + "/rpc" + (token ? "?token=" + encodeURIComponent(token) : "");
}

// ---- the connection -------------------------------------------------------------------------------
function connect() {
  const ws = new WebSocket(rpcUrl());
  page.ws = ws;
  ws.onmessage = (ev) => {
    let msg;
    try { msg = JSON.parse(ev.data); } catch (e) { return; }
    onMessage(msg);
  };
  ws.onclose = () => {
    if (page.ws !== ws) return;
    page.ws = null;
    page.role = "none";
    for (const [, p] of page.pending) { clearTimeout(p.timer); p.reject(new Error("connection lost")); }
    page.pending.clear();
    clearInterval(page.pollTimer);
    setConn("down", "not connected: retrying");
    showWaiting("waiting for the robot…");
    updateButtons();
    setTimeout(connect, 1000);
  };
}

function call(method, params) {
  return new Promise((resolve, reject) => {
    const ws = page.ws;
    if (!ws || ws.readyState !== WebSocket.OPEN) { reject(new Error("not connected")); return; }
    const id = page.nextId++;
    const timer = setTimeout(() => { page.pending.delete(id); reject(new Error(method + ": no reply in 5 s")); },
                             CALL_TIMEOUT_MS);
    page.pending.set(id, { resolve, reject, timer });
    ws.send(JSON.stringify({ jsonrpc: "2.0", id, method, params: params || {} }));
  });
}

function onMessage(msg) {
  if (Array.isArray(msg)) { msg.forEach(onMessage); return; }
  if (msg.id !== undefined && msg.id !== null && page.pending.has(msg.id)) {
    const p = page.pending.get(msg.id);
    page.pending.delete(msg.id);
    clearTimeout(p.timer);
    if (msg.error) {
      const err = new Error(msg.error.message);
      err.code = msg.error.code;
      p.reject(err);
    } else {
      p.resolve(msg.result);
    }
    return;
  }
  if (msg.method === "session") onSession(msg.params);
  else if (msg.method === "telemetry") onTelemetry(msg.params);
  else if (msg.method === "lease.lost") say(`client ${msg.params.holder} took the lease: this page no longer drives`, true);
}

function onSession(s) {
  page.role = s.role;
  page.why = s.why;
  if (s.role === "none") {
    setConn("limited", "e-stop only — " + s.why);
    showWaiting("no status: this page may only e-stop");
    $("token-why").textContent = s.why;
    if (!$("token-dialog").open) openDialog($("token-dialog"));
  } else {
    setConn("up", `${s.role} · client ${s.client}`);
    start();
  }
  updateButtons();
}

async function start() {
  try {
    await call("subscribe", { topics: ["/pose"], max_rate_hz: 5 });
    await call("subscribe", { topics: ["/fsm/transition", "/fault"], max_rate_hz: null });
  } catch (e) { say("subscribe: " + e.message, true); }
  loadMissions();
  clearInterval(page.pollTimer);
  page.pollTimer = setInterval(poll, POLL_MS);
  poll();
}

async function poll() {
  try {
    render(await call("status"));
  } catch (e) {
    // the next poll tries again; past STALE_MS without an answer the page says it is waiting
    if (performance.now() - page.statusAt > STALE_MS) showWaiting("waiting for the robot…");
  }
}

// No status yet, or none any more: the state box says so in words (a "—" alone reads as "nothing
// there", not "not known"); the last known figures stay, greyed, and no command is offered on them.
function showWaiting(text) {
  page.stale = true;
  const s = $("state");
  s.textContent = text;
  s.className = "state state-waiting";
  if (page.status) document.body.classList.add("stale");
  renderFaults();
  if (!page.missions.length) $("missions").replaceChildren(Object.assign(document.createElement("p"),
    { className: "none", textContent: text }));
  updateButtons();
}

let pollSoonTimer = null;
function pollSoon() {
  if (pollSoonTimer === null) pollSoonTimer = setTimeout(() => { pollSoonTimer = null; poll(); }, 50);
}

// ---- telemetry: the track, and state changes at once -------------------------------------------------
const recentFaults = [];
function onTelemetry(p) {
  const m = p.msg;
  if (p.topic === "/pose") {
    if (m && m.valid && m.x_m !== null && m.y_m !== null) addTrack(m.x_m, m.y_m);
    page.lastPose = m;
  } else if (p.topic === "/fsm/transition") {
    pollSoon();  // a state or phase change: shown now, not at the next poll
  } else if (p.topic === "/fault") {
    recentFaults.unshift(m);
    recentFaults.length = Math.min(recentFaults.length, 5);
    renderFaults();
  }
}

function addTrack(x, y) {
  const last = page.track[page.track.length - 1];
  if (last && Math.hypot(x - last[0], y - last[1]) < 0.01) return;
  page.track.push([x, y]);
  if (page.track.length > TRACK_MAX) page.track.splice(0, page.track.length - TRACK_MAX);
  const first = page.track[0];
  page.trackSpan = Math.max(page.trackSpan || 0, Math.hypot(x - first[0], y - first[1]));
  $("plan").dataset.points = String(page.track.length);
  $("plan").dataset.span = page.trackSpan.toFixed(2);  // metres from the track's start: for tests and kiosks
  drawSoon();
}

// ---- rendering ---------------------------------------------------------------------------------------
const CAUSES = { estop: "e-stop", done: "mission done", aborted: "aborted" };
const causeText = (c) => CAUSES[c] || String(c).replace(/_/g, " ");

// The mission's figures: live while it runs; once it has stopped (the daemon's status then has no
// mission) the last ones seen stay, marked stopped, with the stop's step and cycle and its cause
// when status gives them (last_stop, pause_cause: absent from an older daemon, and then not shown).
function renderRun(st) {
  if (st.mission) {
    page.run = { mission: st.mission, step: st.step, steps: st.steps, cycle: st.cycle, row: st.row,
                 maneuver: st.maneuver, leg: st.leg };
  }
  const stop = st.state === "PAUSED" && st.pause_cause ? st.pause_cause : st.last_stop || null;
  const ended = !st.mission && (page.run !== null || stop !== null);
  // a stop outside any mission (an e-stop from IDLE: step -1) is not the last mission's: no figures for it
  const outside = stop !== null && known(stop.step) && stop.step < 0;
  const was = ended && !outside;
  if (was && stop) {  // the stop's own step and cycle: newer than the last poll that saw the mission
    page.run = page.run || {};
    if (known(stop.step)) page.run.step = stop.step;
    if (known(stop.cycle)) page.run.cycle = stop.cycle;
  }
  const r = st.mission || was ? page.run || {} : {};
  const has = st.mission || was;
  const text = (id, v) => { $(id).textContent = v; $(id).title = v; };
  text("mission", r.mission || "—");
  text("step", has && known(r.step) ? `${r.step + 1}${r.steps ? " / " + r.steps : ""}` : "—");
  text("maneuver", r.maneuver ? (r.leg && r.leg !== r.maneuver ? `${r.maneuver}: ${r.leg}` : r.maneuver) : "—");
  text("cycle", has && known(r.cycle) ? String(r.cycle) : "—");
  text("row", known(r.row) ? String(r.row + 1) : "—");
  const done = ended && stop !== null && stop.cause === "done";
  $("facts").classList.toggle("was", was);
  $("facts").classList.toggle("done", done);
  const last = $("last");
  const paused = st.state === "PAUSED";
  if (ended || (paused && stop)) {
    const tag = paused ? "PAUSED" : done ? "DONE" : "STOPPED";
    let why = stop && stop.cause ? causeText(stop.cause) : "";
    const reason = stop && stop.reason ? stop.reason : "";
    if (reason) why = reason.toLowerCase().includes(why.toLowerCase()) ? reason : `${why} — ${reason}`;
    if (!why) why = "cause not reported";
    $("last-tag").textContent = tag;
    $("last-why").textContent = why;
    last.title = why;
    last.className = "last" + (paused ? " paused" : done ? " done" : "");
    last.hidden = false;
  } else {
    last.hidden = true;
  }
}

const fmt = (v, digits, unit) => (v === null || v === undefined || Number.isNaN(v)) ? "—"
  : `${Number(v).toFixed(digits)}${unit ? " " + unit : ""}`;

const known = (v) => v !== null && v !== undefined;

function render(st) {
  page.status = st;
  page.statusAt = performance.now();
  page.stale = false;
  document.body.classList.remove("stale");
  const s = $("state");
  s.textContent = st.state;
  s.className = "state state-" + st.state;
  $("phase").textContent = st.phase;
  $("phase").title = st.phase;
  renderRun(st);
  const pw = st.power || {};
  $("soc").textContent = pw.soc === null || pw.soc === undefined ? "—" : `${Math.round(100 * pw.soc)} %`;
  $("power").textContent = fmt(st.power_w, 0, "W");
  $("volts").textContent = fmt(pw.volts, 1, "V");
  $("energy").textContent = fmt(st.energy_wh, 1, "Wh");
  const h = pw.autonomy_h, c = pw.autonomy_cycles;
  $("autonomy").textContent = fmt(h, 1, "h");
  $("autonomy-cycles").textContent = known(h) && known(c) ? `${Math.floor(c)} cycles` : "";
  if (st.x_m !== null && st.y_m !== null && page.track.length === 0) addTrack(st.x_m, st.y_m);
  renderFaults();
  updateButtons();
  drawSoon();
}

function renderFaults() {
  const st = page.status;
  const ul = $("faults");
  const items = [];
  if (st) {
    for (const r of st.reasons || []) items.push([st.state === "PAUSED" ? "warn" : "", `${st.state}: ${r}`]);
    // why it is paused (a lease that ran out, the recorder down) even once the condition has cleared
    const why = st.state === "PAUSED" ? st.pause_cause : null;
    if (why) items.push(["warn", `paused: ${why.cause}${why.reason && why.reason !== why.cause ? " — " + why.reason : ""}`]);
    if (st.failsafe && st.failsafe !== "none") items.push(["warn", `failsafe: ${st.failsafe}`]);
    if (st.recorder === "down") items.push(["", `recorder down: ${st.recorder_reason}`]);
  }
  for (const f of recentFaults) {
    const text = `${f.source}: ${f.reason}${f.action ? " → " + f.action : ""}`;
    if (!items.some((i) => i[1].endsWith(f.reason))) items.push([f.action === "warn" ? "warn" : "", text]);
  }
  // "none" only while the robot says so: before its first status, or once it is gone, it is not known
  const empty = !page.status ? "not known: no status yet" : page.stale ? "not known: no status" : "none";
  ul.replaceChildren(...(items.length ? items : [["none", empty]]).map(([cls, text]) => {
    const li = document.createElement("li");
    if (cls) li.className = cls;
    li.textContent = text;
    return li;
  }));
}

function updateButtons() {
  const st = page.status ? page.status.state : null;
  const op = RANK[page.role] >= RANK.operator && page.ws !== null && !page.stale;
  $("start").disabled = !(op && st === "IDLE" && page.selected);
  $("pause").disabled = !(op && st === "RUNNING");
  $("resume").disabled = !(op && st === "PAUSED");
  $("abort").disabled = !(op && (st === "RUNNING" || st === "PAUSED"));
  $("reset").disabled = !(op && (st === "ESTOP" || st === "FAULT"));
  for (const b of $("missions").querySelectorAll("button")) b.disabled = !op;
}

function setConn(cls, text) {
  const c = $("conn");
  c.className = "conn " + cls;
  c.textContent = text;
}

let sayTimer = null;
function say(text, error) {
  const m = $("message");
  m.textContent = text;
  m.className = error ? "error" : "";
  clearTimeout(sayTimer);
  sayTimer = setTimeout(() => { m.textContent = ""; }, error ? 10000 : 4000);
}

// ---- the plan view -------------------------------------------------------------------------------------
let drawPending = false;
function drawSoon() {
  if (drawPending) return;
  drawPending = true;
  requestAnimationFrame(() => { drawPending = false; draw(); });
}

function planRows() {
  const st = page.status;
  if (st && st.rows && st.rows.length) return st.rows;
  return page.selected && page.selected.rows ? page.selected.rows : [];
}

function draw() {
  const cv = $("plan");
  const dpr = window.devicePixelRatio || 1;
  const w = cv.clientWidth, h = cv.clientHeight;
  if (cv.width !== Math.round(w * dpr) || cv.height !== Math.round(h * dpr)) {
    cv.width = Math.round(w * dpr); cv.height = Math.round(h * dpr);
  }
  const g = cv.getContext("2d");
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  g.fillStyle = "#fff"; g.fillRect(0, 0, w, h);
  const st = page.status;
  const rows = planRows();
  const pts = [];
  for (const r of rows) { pts.push([r[0], r[1]], [r[2], r[3]]); }
  for (const p of page.track) pts.push(p);
  const robot = st && st.x_m !== null && st.y_m !== null ? [st.x_m, st.y_m, st.heading_deg || 0] : null;
  if (robot) pts.push([robot[0], robot[1]]);
  if (!pts.length) pts.push([0, 0]);
  let x0 = Infinity, x1 = -Infinity, y0 = Infinity, y1 = -Infinity;
  for (const [x, y] of pts) { x0 = Math.min(x0, x); x1 = Math.max(x1, x); y0 = Math.min(y0, y); y1 = Math.max(y1, y); }
  const span = Math.max(x1 - x0, y1 - y0, 6);
  const cx = (x0 + x1) / 2, cy = (y0 + y1) / 2;
  const scale = Math.min(w, h) / (span * 1.2);  // px per metre, equal on both axes
  const X = (x) => w / 2 + (x - cx) * scale;
  const Y = (y) => h / 2 - (y - cy) * scale;  // y up, as in the grid
  // a metre grid (or 5 / 10 m when zoomed out)
  const step = span > 60 ? 10 : span > 15 ? 5 : 1;
  g.strokeStyle = "#d0d0d0"; g.lineWidth = 1;
  const gx0 = Math.floor((cx - w / 2 / scale) / step) * step, gy0 = Math.floor((cy - h / 2 / scale) / step) * step;
  g.beginPath();
  for (let x = gx0; X(x) < w; x += step) { g.moveTo(X(x), 0); g.lineTo(X(x), h); }
  for (let y = gy0; Y(y) > 0; y += step) { g.moveTo(0, Y(y)); g.lineTo(w, Y(y)); }
  g.stroke();
  $("scale").textContent = `grid ${step} m`;
  // rows
  g.strokeStyle = "#2e7d32"; g.lineWidth = 6; g.lineCap = "round";
  for (const r of rows) { g.beginPath(); g.moveTo(X(r[0]), Y(r[1])); g.lineTo(X(r[2]), Y(r[3])); g.stroke(); }
  // track
  if (page.track.length > 1) {
    g.strokeStyle = "#0047ff"; g.lineWidth = 4; g.lineJoin = "round";
    g.beginPath();
    g.moveTo(X(page.track[0][0]), Y(page.track[0][1]));
    for (const [x, y] of page.track) g.lineTo(X(x), Y(y));
    g.stroke();
  }
  // the robot: its 2 m frame, nose marked
  if (robot) {
    const [rx, ry, hd] = robot;
    const a = hd * Math.PI / 180;
    const L = 2.0, W = 0.8;
    g.save();
    g.translate(X(rx), Y(ry));
    g.rotate(-a);
    const s = Math.max(scale, 12 / W);
    const stopped = st && (st.state === "ESTOP" || st.state === "FAULT");
    g.fillStyle = stopped ? "rgba(200, 0, 10, 0.45)" : "rgba(0, 0, 0, 0.3)";  // the track shows through
    g.fillRect(-L * s / 2, -W * s / 2, L * s, W * s);
    g.strokeStyle = stopped ? "#c8000a" : "#000"; g.lineWidth = 4;
    g.strokeRect(-L * s / 2, -W * s / 2, L * s, W * s);
    g.fillStyle = "#ffd400";
    g.beginPath();
    g.moveTo(L * s / 2, 0); g.lineTo(L * s / 2 - W * s * 0.6, -W * s / 2.5); g.lineTo(L * s / 2 - W * s * 0.6, W * s / 2.5);
    g.closePath(); g.fill();
    g.restore();
  }
}
window.addEventListener("resize", drawSoon);

// ---- missions ------------------------------------------------------------------------------------------
async function loadMissions() {
  let res;
  try { res = await call("mission.list"); } catch (e) { say("mission.list: " + e.message, true); return; }
  page.missions = res.missions;
  const box = $("missions");
  const buttons = res.missions.map((m) => {
    const b = document.createElement("button");
    b.dataset.file = m.file;
    b.setAttribute("aria-pressed", String(page.selected !== null && page.selected.file === m.file));
    b.append(m.name);
    const small = document.createElement("small");
    small.textContent = `${m.file} · ${m.summary}`;
    b.append(small);
    b.addEventListener("click", () => select(m, b));
    return b;
  });
  for (const e of res.errors) {
    const p = document.createElement("p");
    p.className = "none";
    p.textContent = `${e.file}: ${e.error}`;
    buttons.push(p);
  }
  box.replaceChildren(...(buttons.length ? buttons : [Object.assign(document.createElement("p"), { textContent: "no mission files" })]));
  updateButtons();
  moreCue();
}

// A touch screen shows no scrollbar until touched: the list's heading says how many there are and
// which way the rest of them lie.
function moreCue() {
  const box = $("missions");
  const n = page.missions.length;
  const below = box.scrollTop + box.clientHeight < box.scrollHeight - 2, above = box.scrollTop > 2;
  const where = below && above ? "▲▼ scroll" : below ? "▼ more below" : above ? "▲ more above" : "";
  $("missions-more").textContent = n ? `· ${n}${where ? " · " + where : ""}` : "";
}
$("missions").addEventListener("scroll", moreCue, { passive: true });
window.addEventListener("resize", moreCue);

function select(m, button) {
  page.selected = m;
  for (const b of $("missions").querySelectorAll("button")) b.setAttribute("aria-pressed", String(b === button));
  updateButtons();
  drawSoon();
}

// ---- commands ------------------------------------------------------------------------------------------
async function command(method, params, done) {
  try {
    const r = await call(method, params);
    if (done) say(done);
    poll();
    return r;
  } catch (e) {
    if (e.code === LEASE_HELD) {
      page.retryAction = () => command(method, params, done);
      say(`${e.message} — press again to take over`, true);
      $("message").onclick = async () => { await command("lease.take"); $("message").onclick = null; page.retryAction(); };
    } else {
      say(`${method}: ${e.message}`, true);
    }
    return null;
  }
}

$("start").addEventListener("click", () => {
  const m = page.selected;
  if (!m) return;
  const params = { name: m.name, steps: m.steps };
  if (m.field) params.field = m.field;
  page.track = [];
  page.trackSpan = 0;
  command("mission.start", params, `started ${m.name}`);
});
$("pause").addEventListener("click", () => command("mission.pause", { reason: "paused on the operator page" }, "paused"));
$("resume").addEventListener("click", () => command("mission.resume", {}, "resumed"));
$("abort").addEventListener("click", () => command("mission.abort", {}, "aborted"));
$("reset").addEventListener("click", () => openDialog($("reset-dialog")));
// Dialogs are opened non-modal, over a veil that leaves the STOP button uncovered: a modal dialog
// would make the rest of the page inert, the e-stop with it.
function openDialog(d) {
  $("veil").hidden = false;
  d.show();
}
for (const d of document.querySelectorAll("dialog")) {
  d.addEventListener("close", () => { if (!document.querySelector("dialog[open]")) $("veil").hidden = true; });
}

$("reset-dialog").addEventListener("close", () => {
  if ($("reset-dialog").returnValue === "reset") command("estop.reset", {}, "e-stop reset: IDLE");
});
$("token-dialog").addEventListener("close", () => {
  const v = $("token-input").value.trim();
  if ($("token-dialog").returnValue === "save" && v) {
    localStorage.setItem("idrive.token", v);
    token = v;
    if (page.ws) page.ws.close();
  }
});

// ---- the e-stop: on the first touch (pointerdown), over the open link or a fresh one ---------------------
const ESTOP_MSG = () => JSON.stringify({ jsonrpc: "2.0", id: page.nextId++, method: "estop",
                                         params: { reason: "e-stop (operator page)" } });
let lastEstop = 0;
function estop(ev) {
  if (ev) ev.preventDefault();
  const now = performance.now();
  if (now - lastEstop < 150) return;  // the pointerdown and the click of one press
  lastEstop = now;
  const t0 = now;
  const b = $("estop");
  b.classList.add("sent");
  const shown = (r) => {
    const s = $("state");
    s.textContent = r.state;
    s.className = "state state-" + r.state;
    say(`E-STOP: ${r.state} (${Math.round(performance.now() - t0)} ms)`);
    poll();
  };
  if (page.ws && page.ws.readyState === WebSocket.OPEN) {
    call("estop", { reason: "e-stop (operator page)" }).then(shown, (e) => { say("E-STOP: " + e.message, true); estopFresh(shown); });
  } else {
    estopFresh(shown);
  }
}

function estopFresh(shown) {
  // the page's link is down or did not answer: a connection of its own, for this one request
  say("E-STOP: not connected — sending on a new connection…", true);
  const w = new WebSocket(rpcUrl());
  w.onopen = () => w.send(ESTOP_MSG());
  w.onmessage = (ev) => {
    let m;
    try { m = JSON.parse(ev.data); } catch (e) { return; }
    if (m.result && m.result.state) { shown(m.result); w.close(); }
  };
  w.onerror = () => say("E-STOP NOT DELIVERED: the daemon cannot be reached — use the robot's e-stop", true);
}

$("estop").addEventListener("pointerdown", estop);
$("estop").addEventListener("click", estop);
document.addEventListener("keydown", (ev) => { if (ev.key === "Escape" && !document.querySelector("dialog[open]")) estop(ev); });

connect();
drawSoon();
