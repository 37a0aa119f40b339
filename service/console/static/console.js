// scancell operator console: the tasks of a cell, their fronts, a candidate's preview, selection,
// execution and scan quality. Live state comes over a WebSocket (a snapshot, then every change);
// details come from the JSON API. Errors are shown as the contract's "CODE: message (field)".
"use strict";

const $ = (id) => document.getElementById(id);
const STATE_TEXT = {
  queued: "queued", planning: "planning", front_ready: "front ready: choose a candidate", selected: "selected",
  executing: "executing", executed: "executed: assembling the scan", done: "done", refused: "refused by the robot",
  fault: "robot fault", failed: "planning failed",
};
const POLICY_TEXT = { knee: "knee", min_time: "fastest", min_jerk: "smoothest", min_energy: "least energy" };
const JOINT_COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b"];
const REASON_COLOURS = ["#1f8a4c", "#b3261e", "#b26b00", "#6a3fb5", "#1f5fbf", "#7a7a7a", "#c2185b"];

const stats = window.consoleStats = { update_latency_ms: [], arm_frames: 0, arm_drawn_t: [], select_feedback_ms: null };
const ui = { tasks: new Map(), current: null, detail: null, candidate: null, part: null, ws: null, retry: 0,
             me: null, shownAfter: null, detailKey: null, events: new Map(), robot: null, arm: null,
             runs: new Map(), confirmFor: null, selecting: null, sort: { key: "index", dir: "asc" },
             preview: null, armPlotted: null, auditFor: null };
const PLOT_CONFIG = { responsive: true, displaylogo: false };
const M_AXES = { xaxis: { title: { text: "x [m]" } }, yaxis: { title: { text: "y [m]" } },
                 zaxis: { title: { text: "z [m]" } }, aspectmode: "data" };

function fmt(v, digits = 2, unit = "") {
  if (v === null || v === undefined || Number.isNaN(v)) return "–";
  return `${Number(v).toFixed(digits)}${unit ? " " + unit : ""}`;
}
function pct(v) { return v === null || v === undefined ? "–" : `${(100 * v).toFixed(1)} %`; }
function clock(ns) { return ns ? new Date(ns / 1e6).toLocaleTimeString() : ""; }
function secs(s) { return s >= 90 ? `${Math.floor(s / 60)} min ${Math.round(s % 60)} s` : `${Math.max(0, s).toFixed(0)} s`; }
function errorText(doc) {
  if (!doc || typeof doc !== "object") return String(doc);
  const field = doc.details && doc.details.field ? ` (field: ${doc.details.field})` : "";
  return `${doc.code || "ERROR"}: ${doc.message || ""}${field}`;
}

async function api(path, options = {}) {
  let resp;
  try {
    resp = await fetch(path, { credentials: "same-origin", ...options });
  } catch (e) {
    throw { code: "UNREACHABLE_CONSOLE", message: "the console does not answer; it may be restarting" };
  }
  let doc = null;
  try { doc = await resp.json(); } catch (e) { doc = { code: "INTERNAL", message: `HTTP ${resp.status}` }; }
  if (!resp.ok) {
    if (resp.status === 401 && path !== "/api/login" && !path.endsWith("/select")) showLogin();
    throw doc;
  }
  return doc;
}
const post = (path, body) => api(path, { method: "POST", headers: { "Content-Type": "application/json" },
                                          body: JSON.stringify(body) });

// --- login ---------------------------------------------------------------------------------
function showLogin(message) {
  if (ui.ws) { ui.ws.onclose = null; ui.ws.close(); ui.ws = null; }
  $("app").hidden = true; $("logout").hidden = true; $("stop-robot").hidden = true; $("who").textContent = "";
  $("state-strip").hidden = true; $("faults").hidden = true;
  $("login-view").hidden = false;
  $("login-error").textContent = message || "";
}
$("login-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  $("login-error").textContent = "";
  try {
    await post("/api/login", { operator: $("login-operator").value, password: $("login-password").value });
    $("login-password").value = "";
    await start();
  } catch (e) { $("login-error").textContent = errorText(e); }
});
$("stop-robot").addEventListener("click", async () => {
  try {
    const r = await post("/api/robot/stop", {});
    banner(`protective stop sent by ${r.operator}`);
    setTimeout(() => { if ($("banner").textContent.startsWith("protective stop")) banner(null); }, 5000);
  } catch (e) { banner(`the stop was not sent: ${errorText(e)}: use the cell's emergency stop`); }
});
$("logout").addEventListener("click", async () => { try { await post("/api/logout", {}); } catch (e) { } showLogin(); });

async function start() {
  ui.me = await api("/api/me");
  $("login-view").hidden = true; $("app").hidden = false; $("logout").hidden = false; $("stop-robot").hidden = false;
  $("state-strip").hidden = false;
  $("who").textContent = `operator ${ui.me.operator}${ui.me.signed ? " (signs selections)" : ""}`;
  $("cell-id").textContent = ui.me.cell_id;
  connect();
}

// --- live state ------------------------------------------------------------------------------
function connect() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  ui.ws = ws;
  ws.onopen = () => { ui.retry = 0; banner(null); };
  ws.onmessage = (m) => onEvent(JSON.parse(m.data));
  ws.onclose = (ev) => {
    if (ev.code === 4401) { showLogin("your session has ended: log in again"); return; }
    const wait = Math.min(5000, 500 * 2 ** ui.retry++);
    banner(`connection to the console lost: reconnecting in ${(wait / 1000).toFixed(1)} s`);
    setLink(false, "console unreachable");
    setTimeout(() => { if (ui.ws === ws) connect(); }, wait);
  };
}
function banner(text) { $("banner").hidden = !text; $("banner").textContent = text || ""; }
function setLink(up, text) {
  const el = $("link");
  el.className = "badge " + (up ? "up" : "down");
  el.textContent = text;
}

function onEvent(ev) {
  if (ev.type === "snapshot") {
    $("cell-id").textContent = ev.cell_id;
    ui.tasks.clear();
    for (const t of ev.tasks) ui.tasks.set(t.task_id, t);
    ui.events.clear();
    for (const e of ev.events || []) ui.events.set(e.id, e);
    showLink(ev.link); showAlive(ev.alive); showRobot(ev.robot);
    renderTasks(); renderEvents();
    if (ui.current) refreshDetail(true);
    if (ev.arm) showArm(ev.arm);
  } else if (ev.type === "event") {
    ui.events.set(ev.event.id, ev.event);
    renderEvents();
  } else if (ev.type === "arm") {
    showArm(ev.arm);
  } else if (ev.type === "task") {
    if (ev.stamp_ns) {   // the message's age when the page has it (the sender's clock; the cell's hosts are synchronised)
      stats.update_latency_ms.push([Date.now() - ev.stamp_ns / 1e6, ev.task.state]);
      if (stats.update_latency_ms.length > 1000) stats.update_latency_ms.shift();
    }
    ui.tasks.set(ev.task.task_id, ev.task);
    noteRun(ev.task);
    renderTasks();
    if (ev.task.task_id === ui.current) refreshDetail(false);
    checkConfirm(ev.task);
    showState();
  } else if (ev.type === "robot") showRobot(ev.robot);
  else if (ev.type === "alive") showAlive(ev.alive);
  else if (ev.type === "link") showLink(ev.link);
}
function showLink(link) {
  if (!link) return;
  setLink(link.zenoh, link.zenoh ? "cell link up" : "cell link down: reconnecting");
  if (!link.zenoh) banner("the console has lost its link to the cell's Zenoh router; it reconnects by itself");
  else if ($("banner").textContent.startsWith("the console has lost")) banner(null);
}
function showAlive(alive) { $("alive").textContent = alive && alive.length ? `alive: ${alive.join(", ")}` : "no component alive"; }
function showRobot(r) {
  ui.robot = r;
  $("robot").textContent = r ? `robot ${r.state}${r.state === "executing" ? " " + pct(r.progress) : ""}` : "robot: no status yet";
  $("robot").className = "badge " + (r ? r.state : "");
  showState();
}

// --- the state at a glance: the task shown, the robot, progress with time remaining, active faults
function noteRun(t) {
  if (t.state !== "executing") return;
  const run = ui.runs.get(t.task_id);
  if (!run) ui.runs.set(t.task_id, { t0: Date.now(), p0: t.progress || 0 });
}
function remainingS(t) {
  // from the progress seen since the run started (the arm's own pace), else the candidate's planned time
  const p = t.progress || 0, run = ui.runs.get(t.task_id);
  if (run && p - run.p0 > 0.02) return ((Date.now() - run.t0) / 1000) * (1 - p) / (p - run.p0);
  const c = ui.detail && ui.detail.task_id === t.task_id && ui.detail.candidates_detail &&
            ui.detail.candidates_detail[t.candidate];
  return c ? c.time_s * (1 - p) : null;
}
function showState() {
  const t = ui.tasks.get(ui.current);
  $("state-task").textContent = t ? `task ${t.task_id}: ${STATE_TEXT[t.state] || t.state}` : "no task";
  const r = ui.robot;
  $("state-robot").textContent = r ? `robot ${r.state}` + (r.trajectory_id ? ` (trajectory ${r.trajectory_id})` : "") : "";
  let prog = "";
  if (t && t.state === "executing") {
    const rem = remainingS(t);
    prog = `executing ${pct(t.progress)}` + (rem != null ? `, about ${secs(rem)} remaining` : "");
  } else if (t && (t.state === "planning" || t.state === "queued")) {
    prog = taskLine(t);
  }
  $("state-progress").textContent = prog;
  const open = [...ui.events.values()].filter((e) => !e.acked_by && e.severity === "fault");
  const faults = open.length + (r && r.state === "fault" && !open.some((e) => e.text.startsWith("robot fault")) ? 1 : 0);
  $("state-faults").textContent = faults ? `active faults: ${faults}` + (open.length ? ` (latest: ${open[open.length - 1].text})` : "") : "";
  const unacked = [...ui.events.values()].filter((e) => !e.acked_by).length;
  $("faults").hidden = !unacked;
  $("faults").textContent = `${unacked} to acknowledge`;
}
$("faults").addEventListener("click", () => {
  const first = document.querySelector("#event-list li:not(.acked) button");
  if (first) first.focus();
});

// --- events, acknowledged by an operator (every page sees who)
function renderEvents() {
  const list = $("event-list");
  list.replaceChildren();
  const events = [...ui.events.values()].sort((a, b) => b.id - a.id);
  $("no-events").hidden = events.length > 0;
  for (const e of events.slice(0, 50)) {
    const li = document.createElement("li");
    li.className = `${e.severity}${e.acked_by ? " acked" : ""}`;
    li.dataset.eventId = e.id;
    li.innerHTML = `<span class="when"></span><span class="text"></span><div class="ack"></div>`;
    li.querySelector(".when").textContent = clock(e.stamp_ns);
    li.querySelector(".text").textContent = e.text;
    if (e.acked_by) {
      li.querySelector(".ack").textContent = `acknowledged by ${e.acked_by} at ${clock(e.acked_ns)}`;
    } else {
      const b = document.createElement("button");
      b.textContent = "Acknowledge";
      b.addEventListener("click", async () => {
        b.disabled = true;
        try { ui.events.set(e.id, await post(`/api/events/${e.id}/ack`, {})); renderEvents(); }
        catch (err) { b.disabled = false; banner(`not acknowledged: ${errorText(err)}`); }
      });
      li.querySelector(".ack").append(b);
    }
    list.append(li);
  }
  showState();
}

function renderTasks() {
  // the list is rebuilt only when its order changes; otherwise each entry is updated where it is, so a
  // focused entry keeps the keyboard's focus while the cell's updates stream in
  const list = $("task-list");
  const tasks = [...ui.tasks.values()].sort((a, b) => (b.updated_ns || 0) - (a.updated_ns || 0));
  $("no-tasks").hidden = tasks.length > 0;
  const want = tasks.map((t) => t.task_id).join("\n");
  const have = [...list.children].map((li) => li.dataset.entry).join("\n");
  if (want !== have) {
    const focused = document.activeElement && document.activeElement.dataset ? document.activeElement.dataset.taskId : null;
    list.replaceChildren(...tasks.map((t) => taskEntry(t.task_id)));
    const again = focused && list.querySelector(`button.task[data-task-id="${CSS.escape(focused)}"]`);
    if (again) again.focus();
  }
  for (const t of tasks) {
    const b = list.querySelector(`button.task[data-task-id="${CSS.escape(t.task_id)}"]`);
    b.className = "task" + (t.task_id === ui.current ? " current" : "");
    b.dataset.state = t.state;
    b.setAttribute("aria-current", t.task_id === ui.current ? "true" : "false");
    b.querySelector(".state").className = `state ${t.state}`;
    b.querySelector(".state").textContent = t.state.replace("_", " ");
    b.querySelector(".line").textContent = taskLine(t);
  }
  if (!ui.current && tasks.length) openTask(tasks[0].task_id);
}
function taskEntry(taskId) {
  const li = document.createElement("li");
  li.dataset.entry = taskId;
  const b = document.createElement("button");
  b.className = "task";
  b.dataset.taskId = taskId;
  b.innerHTML = `<span class="state"></span><div class="id"></div><div class="muted line"></div>`;
  b.querySelector(".id").textContent = taskId;
  b.addEventListener("click", () => openTask(taskId));
  b.addEventListener("keydown", (ev) => {         // up and down move between tasks; Enter or Space opens one
    if (ev.key !== "ArrowDown" && ev.key !== "ArrowUp") return;
    ev.preventDefault();
    const all = [...document.querySelectorAll("button.task")];
    const next = all[all.indexOf(b) + (ev.key === "ArrowDown" ? 1 : -1)];
    if (next) next.focus();
  });
  li.append(b);
  return li;
}
function taskLine(t) {
  switch (t.state) {
    case "planning": return t.generation != null ? `generation ${t.generation}/${t.generations}` +
      (t.best ? `, fastest ${fmt(t.best[0])} s` : "") : `${t.stage} (${fmt((t.elapsed_ms || 0) / 1000, 1)} s)`;
    case "front_ready": return t.candidates != null ? `${t.candidates} candidates, recommended ${t.recommended}` :
      "front ready";
    case "selected": return `candidate ${t.candidate} by ${t.operator || "?"}`;
    case "executing": return `candidate ${t.candidate} by ${t.operator || "?"}: ${pct(t.progress)}`;
    case "done": return (t.quality ? `coverage ${pct(t.quality.coverage)}` : "scanned") +
      (t.verdict ? `, part ${t.verdict}` : "");
    case "failed": case "fault": case "refused": return `${t.code || ""} ${t.message || ""}`.trim();
    default: return "";
  }
}

// --- a task ----------------------------------------------------------------------------------
function openTask(taskId) {
  const other = ui.current !== taskId, auditOpen = ui.auditFor !== null;
  if (other) {
    ui.candidate = null; ui.detail = null; ui.shownAfter = null; ui.detailKey = null; ui.preview = null;
    ui.armPlotted = null;
    $("audit").hidden = true; $("audit").textContent = ""; ui.auditFor = null;
    $("front-view").hidden = true; $("candidate").hidden = true; $("after-view").hidden = true;
  }
  ui.current = taskId;
  renderTasks();
  refreshDetail(true);
  showState();
  if (other && auditOpen) loadAudit();                      // the audit panel follows the task
}
async function loadAudit() {
  const id = ui.current;
  if (!id) return;
  ui.auditFor = id;
  $("audit").hidden = false;
  $("audit").dataset.taskId = id;
  $("audit").textContent = `auditing task ${id}…`;
  try {
    const r = await api(`/api/tasks/${encodeURIComponent(id)}/audit`);
    if (ui.auditFor === id) $("audit").textContent = r.text;
  } catch (e) { if (ui.auditFor === id) $("audit").textContent = `no audit of task ${id}: ${errorText(e)}`; }
}
$("audit-button").addEventListener("click", () => {
  if (ui.auditFor === ui.current) { $("audit").hidden = true; ui.auditFor = null; return; }
  loadAudit();
});

async function refreshDetail(force) {
  const t = ui.tasks.get(ui.current);
  if (!t) return;
  $("detail").hidden = false;
  $("task-title").textContent = t.task_id;
  $("task-state").innerHTML = "";
  const st = document.createElement("span");
  st.className = `state ${t.state}`; st.textContent = STATE_TEXT[t.state] || t.state;
  $("task-state").append(st);
  showPlanning(t); showSelection(t); showRun(t); showSelecting();
  showError(["failed", "fault", "refused"].includes(t.state) ? { code: t.code, message: t.message, details:
    t.reason && t.reason.field ? { field: t.reason.field } : {} } : null);
  const key = `${t.has_front}|${t.has_result}|${t.candidates}|${t.state === "done"}|${t.has_cloud}`;
  if (t.has_front && (force || key !== ui.detailKey)) {
    ui.detailKey = key;
    try {
      ui.detail = await api(`/api/tasks/${encodeURIComponent(t.task_id)}`);
      if (ui.detail.candidates_detail) showFront(ui.detail);
    } catch (e) { showError(e); }
  }
  if (t.state === "done" && (force || ui.shownAfter !== key)) { ui.shownAfter = key; showAfter(t); }
  if (t.state !== "done") $("after-view").hidden = true;
}

function showError(doc) { $("error-box").hidden = !doc; $("error-box").textContent = doc ? errorText(doc) : ""; }

function showPlanning(t) {
  const on = t.state === "planning" || t.state === "queued";
  $("planning").hidden = !on;
  if (!on) return;
  $("plan-progress").value = t.generations ? t.generation / t.generations : 0;
  $("plan-text").textContent = taskLine(t) + (t.via_points ? `, ${t.via_points} via-points` : "");
}

function showSelection(t) {
  const on = t.ack || (t.refusals && t.refusals.length) || t.candidate != null;
  $("selection-view").hidden = !on;
  if (!on) { lockSelect(t); return; }
  const a = t.ack || { candidate: t.candidate, operator: t.operator, trajectory_id: t.trajectory_id };
  $("ack").textContent = a.candidate != null ?
    `Candidate ${a.candidate} selected by ${a.operator || (t.auto ? "auto" : "?")}; trajectory ${a.trajectory_id || "…"}` +
    (a.robot_alive === false ? " (warning: no robot was alive when it was sent)" : "") : "";
  const ul = $("refusals");
  ul.replaceChildren();
  for (const r of t.refusals || []) {
    const li = document.createElement("li");
    const what = r.candidate != null ? `candidate ${r.candidate}` : `policy ${r.policy}`;
    li.textContent = `Refused: ${r.operator || "someone"} asked for ${what}: ${r.code}: ${r.message}`;
    ul.append(li);
  }
  lockSelect(t);
}
function lockSelect(t) {
  const busy = ui.selecting && ui.selecting.task_id === t.task_id;
  for (const b of document.querySelectorAll("#select-button")) b.disabled = t.state !== "front_ready" || !!busy;
  for (const b of document.querySelectorAll("[data-policy]")) b.disabled = false;   // previews stay free
}

function showRun(t) {
  const on = ["executing", "executed", "done", "fault"].includes(t.state) && t.trajectory_id;
  $("run-view").hidden = !on;
  if (!on) return;
  $("run-progress").value = t.progress || (t.state === "done" || t.state === "executed" ? 1 : 0);
  const rem = t.state === "executing" ? remainingS(t) : null;
  $("run-text").textContent = t.state === "executing" ? `${pct(t.progress)} of trajectory ${t.trajectory_id}` +
    (rem != null ? `, about ${secs(rem)} remaining` : "") :
    t.state === "fault" ? `fault: ${t.message || ""}` : "trajectory executed";
  if (ui.arm && ui.arm.trajectory_id === t.trajectory_id && ui.armPlotted !== t.trajectory_id) showArm(ui.arm);
}

// --- the arm as it moves (joint states, at most 10 Hz): link origins over the part and the planned
// tcp path, and a cursor on the joint profiles at the trajectory's time
const ARM_DRAW_MS = 500;           // the 3-D arm is redrawn at most this often (the newest frame; WebGL without a GPU is slow)
function showArm(arm) {
  ui.arm = arm;
  stats.arm_frames += 1;
  if (ui.armTimer) return;          // a redraw is due: it takes the newest frame
  const wait = Math.max(0, ARM_DRAW_MS - (performance.now() - (ui.armDrawn || 0)));
  ui.armTimer = setTimeout(() => { ui.armTimer = null; ui.armDrawn = performance.now(); drawArm(ui.arm); }, wait);
}
function drawArm(arm) {
  const t = ui.tasks.get(ui.current);
  if (!t || !arm || arm.trajectory_id !== t.trajectory_id || $("run-view").hidden) return;
  const P = arm.points_W, n = P.length;
  const arm3 = [0, 1, 2].map((k) => P.slice(0, n - 1).map((p) => p[k]));
  const laser = [0, 1, 2].map((k) => P.slice(n - 2).map((p) => p[k]));
  const el = $("arm-plot");
  el.dataset.t = arm.t != null ? arm.t.toFixed(3) : "";
  stats.arm_drawn_t.push(arm.t);                    // the trajectory times drawn (the newest 200)
  if (stats.arm_drawn_t.length > 200) stats.arm_drawn_t.shift();
  if (ui.armPlotted !== t.trajectory_id) {
    const traces = [
      { type: "scatter3d", mode: "lines+markers", x: arm3[0], y: arm3[1], z: arm3[2], name: "arm (joint states)",
        line: { color: "#333", width: 8 }, marker: { size: 3, color: "#333" } },
      { type: "scatter3d", mode: "lines", x: laser[0], y: laser[1], z: laser[2], name: "scanner to tcp",
        line: { color: "#d62728", width: 3, dash: "dash" } },
    ];
    if (ui.part) {
      const V = ui.part.vertices, T = ui.part.triangles;
      traces.push({ type: "mesh3d", x: V[0], y: V[1], z: V[2], i: T[0], j: T[1], k: T[2], color: "lightsteelblue",
                    opacity: 0.5, name: ui.part.name, hoverinfo: "name" });
    }
    if (ui.preview && ui.preview.candidate === t.candidate) {
      const [x, y, z] = ui.preview.tcp;
      traces.push({ type: "scatter3d", mode: "lines", x, y, z, line: { color: "#1f8a4c", width: 2 }, name: "planned tcp path" });
    }
    Plotly.react(el, traces, { margin: { t: 10, l: 0, r: 0, b: 0 }, scene: M_AXES, legend: { orientation: "h" },
                               uirevision: t.trajectory_id }, PLOT_CONFIG);
    ui.armPlotted = t.trajectory_id;
  } else {
    Plotly.restyle(el, { x: [arm3[0], laser[0]], y: [arm3[1], laser[1]], z: [arm3[2], laser[2]] }, [0, 1]);
  }
  if (arm.t != null && ui.preview && ui.preview.candidate === t.candidate) showCursor(arm.t);
}
// the joint cursor: a line over the profiles at the trajectory's time (an element moved over the plot,
// so the plot itself is not redrawn); every profile shares the time axis
function showCursor(tS) {
  const gd = $("joint-plot"), xa = gd._fullLayout && gd._fullLayout.xaxis;
  if (!xa) return;
  let el = gd.querySelector(".joint-cursor");
  if (!el) {
    el = document.createElement("div");
    el.className = "joint-cursor";
    el.title = "now";
    gd.append(el);
  }
  const top = gd._fullLayout.margin.t, bottom = gd._fullLayout.height - gd._fullLayout.margin.b;
  el.style.left = `${xa._offset + xa.l2p(tS)}px`;
  el.style.top = `${top}px`;
  el.style.height = `${Math.max(0, bottom - top)}px`;
  gd.dataset.cursor = tS.toFixed(3);
}

// --- the front -------------------------------------------------------------------------------
function showFront(d) {
  $("front-view").hidden = false;
  const C = d.candidates_detail;
  const three = $("front-3d").checked;
  const text = C.map((c) => `candidate ${c.index}<br>T ${fmt(c.time_s)} s<br>jerk ${fmt(c.jerk_deg_s3)} deg/s³` +
                           `<br>energy ${fmt(c.energy_j, 1)} J`);
  const marker = { color: C.map((c) => c.energy_j), colorscale: "Viridis", size: three ? 5 : 10,
                   colorbar: { title: { text: "energy [J]" } }, line: { width: 0 } };
  const rec = C[d.recommended];
  const traces = three ? [
    { type: "scatter3d", mode: "markers", x: C.map((c) => c.time_s), y: C.map((c) => c.jerk_deg_s3),
      z: C.map((c) => c.energy_j), text, hoverinfo: "text", marker, customdata: C.map((c) => c.index), name: "front" },
    { type: "scatter3d", mode: "markers", x: [rec.time_s], y: [rec.jerk_deg_s3], z: [rec.energy_j],
      marker: { symbol: "diamond", size: 9, color: "red" }, name: `recommended (${d.policy || "knee"})`, hoverinfo: "name" },
  ] : [
    { type: "scatter", mode: "markers", x: C.map((c) => c.time_s), y: C.map((c) => c.jerk_deg_s3), text,
      hoverinfo: "text", marker, customdata: C.map((c) => c.index), name: "front" },
    { type: "scatter", mode: "markers", x: [rec.time_s], y: [rec.jerk_deg_s3], hoverinfo: "name",
      marker: { symbol: "star", size: 18, color: "rgba(0,0,0,0)", line: { color: "red", width: 2 } },
      name: `recommended (${d.policy || "knee"})` },
  ];
  if (ui.candidate != null && C[ui.candidate]) {
    const c = C[ui.candidate];
    traces.push(three ? { type: "scatter3d", mode: "markers", x: [c.time_s], y: [c.jerk_deg_s3], z: [c.energy_j],
                          marker: { size: 10, color: "rgba(0,0,0,0)", line: { color: "#1f5fbf", width: 3 } },
                          name: `candidate ${c.index}`, hoverinfo: "name" }
                      : { type: "scatter", mode: "markers", x: [c.time_s], y: [c.jerk_deg_s3], hoverinfo: "name",
                          marker: { size: 16, color: "rgba(0,0,0,0)", line: { color: "#1f5fbf", width: 3 } },
                          name: `candidate ${c.index}` });
  }
  const layout = three ? { margin: { t: 10, l: 0, r: 0, b: 0 }, scene: { xaxis: { title: { text: "time [s]" } },
                           yaxis: { title: { text: "jerk [deg/s³]" } }, zaxis: { title: { text: "energy [J]" } } } }
                       : { margin: { t: 10 }, xaxis: { title: { text: "execution time [s]" } },
                           yaxis: { title: { text: "jerk (eq. 12) [deg/s³]" } }, hovermode: "closest",
                           legend: { orientation: "h", y: -0.2 } };
  Plotly.react("front-plot", traces, layout, PLOT_CONFIG);
  const plot = $("front-plot");
  plot.removeAllListeners && plot.removeAllListeners("plotly_click");
  plot.on("plotly_click", (ev) => {
    const p = ev.points.find((q) => q.customdata !== undefined);
    if (p) showCandidate(p.customdata);
  });
  renderCandidateTable(d);
  if (ui.candidate == null) showCandidate(d.candidate != null ? d.candidate : d.recommended);   // the chosen one, once chosen
}

// the candidates as a sortable table beside the plot: reachable by keyboard (Tab to a row, arrows,
// Enter or Space previews it) and by touch
function renderCandidateTable(d) {
  const C = [...d.candidates_detail];
  const { key, dir } = ui.sort;
  C.sort((a, b) => (dir === "asc" ? 1 : -1) * (a[key] - b[key]));
  for (const b of document.querySelectorAll("#candidate-table th button")) {
    if (b.dataset.sort === key) b.dataset.dir = dir; else delete b.dataset.dir;
    b.setAttribute("aria-sort", b.dataset.sort === key ? (dir === "asc" ? "ascending" : "descending") : "none");
  }
  const body = $("candidate-table").tBodies[0];
  const focused = document.activeElement && document.activeElement.closest &&
                  document.activeElement.closest("#candidate-table tbody tr");
  const keepFocus = focused ? focused.dataset.index : null;
  body.replaceChildren(...C.map((c) => {
    const tr = document.createElement("tr");
    tr.tabIndex = 0;
    tr.dataset.index = c.index;
    tr.className = (c.index === ui.candidate ? "current" : "") + (c.index === d.recommended ? " recommended" : "");
    tr.setAttribute("aria-selected", c.index === ui.candidate ? "true" : "false");
    for (const v of [String(c.index), fmt(c.time_s, 2), fmt(c.jerk_deg_s3, 1), fmt(c.energy_j, 1)]) {
      const td = document.createElement("td");
      td.className = "num";
      td.textContent = v;
      tr.append(td);
    }
    tr.addEventListener("click", () => showCandidate(c.index));
    tr.addEventListener("keydown", (ev) => {
      if (ev.key === "Enter" || ev.key === " ") { ev.preventDefault(); showCandidate(c.index); }
      else if (ev.key === "ArrowDown" || ev.key === "ArrowUp") {
        ev.preventDefault();
        const next = ev.key === "ArrowDown" ? tr.nextElementSibling : tr.previousElementSibling;
        if (next) { next.focus(); showCandidate(Number(next.dataset.index)); }
      }
    });
    return tr;
  }));
  if (keepFocus !== null) {
    const row = body.querySelector(`tr[data-index="${keepFocus}"]`);
    if (row) row.focus();
  }
}
for (const b of document.querySelectorAll("#candidate-table th button")) {
  b.addEventListener("click", () => {
    ui.sort = { key: b.dataset.sort, dir: ui.sort.key === b.dataset.sort && ui.sort.dir === "asc" ? "desc" : "asc" };
    if (ui.detail && ui.detail.candidates_detail) renderCandidateTable(ui.detail);
  });
}
$("front-3d").addEventListener("change", () => ui.detail && showFront(ui.detail));
for (const b of document.querySelectorAll("[data-policy]")) {
  b.addEventListener("click", () => { if (ui.detail && ui.detail.policies) showCandidate(ui.detail.policies[b.dataset.policy]); });
}

async function showCandidate(index) {
  const d = ui.detail;
  if (!d || !d.candidates_detail) return;
  const first = ui.candidate !== index;
  ui.candidate = index;
  const c = d.candidates_detail[index];
  $("candidate").hidden = false;
  $("candidate").dataset.index = index;
  const policies = Object.entries(d.policies || {}).filter(([, i]) => i === index).map(([p]) => POLICY_TEXT[p]);
  $("candidate-title").textContent = `Candidate ${index}` + (index === d.recommended ? " (recommended)" : "") +
    (policies.length ? ` · ${policies.join(", ")}` : "");
  const speeds = c.pass_speeds_m_s ? c.pass_speeds_m_s.map((v) => fmt(v * 1000, 1)).join(", ") + " mm/s" : "–";
  const rows = [
    ["execution time", fmt(c.time_s, 2, "s")], ["jerk (eq. 12)", fmt(c.jerk_deg_s3, 2, "deg/s³")],
    ["energy", fmt(c.energy_j, 1, "J") + (d.energy_model ? ` (${d.energy_model})` : "")],
    ["certified minimum clearance", c.min_clearance_m != null ? fmt(c.min_clearance_m * 1000, 1, "mm") : "–"],
    ["scan pass speeds", speeds],
    ["predicted coverage", d.scan ? `${pct(d.scan.coverage)} (required ${pct(d.scan.required_coverage)})` : "–"],
    ["largest velocity / acceleration / jerk vs limit", ["velocity_rad_s", "acceleration_rad_s2", "jerk_rad_s3"]
      .map((k) => pct(c.peak_ratio[k])).join(" / ")],
  ];
  $("candidate-figures").replaceChildren(...rows.map(([k, v]) => {
    const tr = document.createElement("tr");
    tr.innerHTML = "<th></th><td class='num'></td>";
    tr.children[0].textContent = k; tr.children[1].textContent = v;
    return tr;
  }));
  $("select-button").textContent = `Select candidate ${index}…`;
  for (const tr of document.querySelectorAll("#candidate-table tbody tr")) {
    const on = Number(tr.dataset.index) === index;
    tr.classList.toggle("current", on);
    tr.setAttribute("aria-selected", on ? "true" : "false");
  }
  if (first) showFront(d);
  try {
    const [p, part] = await Promise.all([api(`/api/tasks/${encodeURIComponent(d.task_id)}/candidates/${index}`),
                                         ui.part ? Promise.resolve(ui.part) : api("/api/part")]);
    ui.part = part;
    if (ui.candidate === index) showPreview(p, part);
  } catch (e) { showError(e); }
}

function showPreview(p, part) {
  // each joint against its own limit: position within its range (-100 % lower end, +100 % upper end),
  // velocity, acceleration and jerk as a percentage of their limits; the dashed lines are the limits
  const kinds = [["position", "position_rad"], ["velocity", "velocity_rad_s"], ["acceleration", "acceleration_rad_s2"],
                 ["jerk", "jerk_rad_s3"]];
  const traces = [];
  const layout = { margin: { t: 20, r: 10 }, grid: { rows: 4, columns: 1, pattern: "independent" }, showlegend: true,
                   legend: { orientation: "h", y: -0.1 }, shapes: [] };
  const tEnd = p.t[p.t.length - 1];
  kinds.forEach(([kind, limKey], k) => {
    const ax = k === 0 ? "" : String(k + 1);
    p[kind].forEach((row, j) => {
      let y = row, text = null;
      if (p.limits) {
        if (kind === "position") {
          const [lo, hi] = p.limits.position_rad[j];
          y = row.map((v) => (200 * (v - lo)) / (hi - lo) - 100);
        } else {
          const m = p.limits[limKey][j];
          y = row.map((v) => (100 * v) / m);
        }
        text = row.map((v) => `${p.joint_names[j]}: ${v.toFixed(3)}`);
      }
      traces.push({ x: p.t, y, text, hovertemplate: text ? "%{text} (%{y:.0f} %)<extra></extra>" : undefined,
        xaxis: "x" + ax, yaxis: "y" + ax, mode: "lines", name: p.joint_names[j], legendgroup: p.joint_names[j],
        showlegend: k === 0, line: { width: 1.2, color: JOINT_COLOURS[j % JOINT_COLOURS.length] } });
    });
    if (p.limits) {
      for (const s of [-100, 100]) traces.push({ x: [0, tEnd], y: [s, s], xaxis: "x" + ax, yaxis: "y" + ax, mode: "lines",
        line: { dash: "dash", color: "red", width: 1 }, name: "limit", showlegend: false, hoverinfo: "skip" });
    }
    layout["yaxis" + ax] = { title: { text: p.limits ? `${kind} [% of limit]` : kind, font: { size: 10 } } };
    for (const [a, b] of p.scan_windows_s) layout.shapes.push({ type: "rect", xref: "x" + ax, yref: `y${ax} domain`,
      x0: a, x1: b, y0: 0, y1: 1, fillcolor: "rgba(31,138,76,0.10)", line: { width: 0 } });
  });
  layout.xaxis4 = { title: { text: "time [s] (scan passes shaded)" } };
  ui.preview = { candidate: p.candidate, tcp: p.tcp };
  Plotly.react("joint-plot", traces, layout, PLOT_CONFIG);
  ui.armPlotted = null;                               // the live arm redraws with this path

  const [x, y, z] = p.tcp;
  const scan = p.t.map((t) => p.scan_windows_s.some(([a, b]) => t >= a && t <= b));
  const masked = (arr, keep) => arr.map((v, i) => (scan[i] === keep ? v : null));
  const V = part.vertices, T = part.triangles;
  Plotly.react("tcp-plot", [
    { type: "mesh3d", x: V[0], y: V[1], z: V[2], i: T[0], j: T[1], k: T[2], color: "lightsteelblue", opacity: 0.6,
      name: part.name, hoverinfo: "name" },
    { type: "scatter3d", mode: "lines", x, y, z, line: { color: "grey", width: 2 }, name: "tcp: transitions" },
    { type: "scatter3d", mode: "lines", x: masked(x, true), y: masked(y, true), z: masked(z, true),
      line: { color: "#1f8a4c", width: 6 }, name: "tcp: scan passes", connectgaps: false },
  ], { margin: { t: 10, l: 0, r: 0, b: 0 }, scene: M_AXES, legend: { orientation: "h" } }, PLOT_CONFIG);
}

// --- selecting -------------------------------------------------------------------------------
$("select-button").addEventListener("click", () => {
  const d = ui.detail, c = d && d.candidates_detail[ui.candidate];
  if (!c) return;
  $("confirm-text").textContent = `Send candidate ${c.index} of task ${d.task_id} to the robot as ${ui.me.operator}? ` +
    `It takes ${fmt(c.time_s)} s; the arm moves as soon as the robot accepts it.`;
  const t = ui.tasks.get(d.task_id);
  ui.confirmFor = { task_id: d.task_id, candidate: c.index, state: t ? t.state : null };
  $("confirm-stale").hidden = true;
  $("confirm-send").disabled = false;
  $("confirm").returnValue = "";
  $("confirm").showModal();
  if (t) checkConfirm(t);
});
// a confirmation is for the task as it was when it opened: once the task moves on (another operator
// selected, the planner auto-selected), it can no longer be sent and says who selected what
function checkConfirm(t) {
  const f = ui.confirmFor;
  if (!f || !$("confirm").open || f.task_id !== t.task_id || t.state === "front_ready") return;
  $("confirm-send").disabled = true;
  const who = t.operator || (t.auto ? "the automatic selection" : "someone");
  $("confirm-stale").hidden = false;
  $("confirm-stale").textContent = t.candidate != null ?
    `Candidate ${t.candidate} of this task was selected by ${who}` +
    (t.trajectory_id ? ` (trajectory ${t.trajectory_id})` : "") + ": this confirmation no longer applies." :
    `The task is now ${STATE_TEXT[t.state] || t.state}: this confirmation no longer applies.`;
}
function showSelecting() {
  const s = ui.selecting, el = $("select-status");
  if (!s || s.task_id !== ui.current) { el.hidden = true; return; }
  el.hidden = false;
  el.className = "status-note";
  el.textContent = `verifying candidate ${s.candidate} before it goes to the robot… ` +
    `${((Date.now() - s.t0) / 1000).toFixed(1)} s`;
}
$("confirm").addEventListener("close", async () => {
  const f = ui.confirmFor;
  ui.confirmFor = null;
  if ($("confirm").returnValue !== "send" || !f || $("confirm-send").disabled) return;
  const index = f.candidate;
  showError(null);
  ui.selecting = { task_id: f.task_id, candidate: index, t0: Date.now() };
  const t0 = performance.now();
  $("select-button").disabled = true;
  showSelecting();
  stats.select_feedback_ms = performance.now() - t0;
  const tick = setInterval(showSelecting, 200);
  try {
    const ack = await post(`/api/tasks/${encodeURIComponent(f.task_id)}/select`, { candidate: index });
    const t = ui.tasks.get(f.task_id);
    if (t) { t.ack = ack; t.candidate = ack.candidate; t.operator = ack.operator; }
    ui.selecting = null;
    if (t) showSelection(t);
    $("select-status").hidden = false;
    $("select-status").textContent = `sent: candidate ${ack.candidate} acknowledged in ` +
      `${((performance.now() - t0) / 1000).toFixed(1)} s`;
  } catch (e) {
    ui.selecting = null;
    showError(e);
    $("select-status").hidden = false;
    $("select-status").className = "status-note error";
    $("select-status").textContent = `not sent: ${errorText(e)}`;
    const t = ui.tasks.get(f.task_id);
    if (t) lockSelect(t);
  } finally { clearInterval(tick); }
});

// --- after the run ---------------------------------------------------------------------------
async function showAfter(t) {
  $("after-view").hidden = false;
  const q = t.quality || {};
  const mm = (v) => (v == null ? "–" : fmt(v * 1000, 2, "mm"));
  const um = (v) => (v == null ? "–" : fmt(v * 1e6, 0, "µm"));
  const rows = [["coverage (scanned)", pct(q.coverage) + (q.coverage_se != null ? ` ± ${(100 * q.coverage_se).toFixed(1)}` : "")], ["accuracy RMS", um(q.accuracy_rms_m)],
                ["accuracy 95th percentile", um(q.accuracy_p95_m)], ["spacing along a pass", mm(q.spacing_along_pass_m)],
                ["spacing across a pass", mm(q.spacing_across_pass_m)], ["measured points", q.points ?? "–"],
                ["assembled cloud points", t.cloud_points ?? "–"]];
  $("quality").replaceChildren(...rows.map(([k, v]) => {
    const tr = document.createElement("tr");
    tr.innerHTML = "<th></th><td class='num'></td>";
    tr.children[0].textContent = k; tr.children[1].textContent = v;
    return tr;
  }));
  const id = encodeURIComponent(t.task_id);
  showVerdict(null);
  showPartVerdict(t, null);
  try {
    const cov = await api(`/api/tasks/${id}/coverage`);
    const traces = [];
    // at most about 8000 of the area samples drawn (each state keeps at least its 400 first): the figures
    // in the title count them all
    const stride = Math.max(1, Math.ceil(cov.x.length / 8000));
    cov.reasons.forEach((reason, r) => {
      const all = cov.planned.map((s, i) => (s === r ? i : -1)).filter((i) => i >= 0);
      const idx = all.filter((i, k) => k < 400 || i % stride === 0);
      if (idx.length) traces.push({ type: "scatter", mode: "markers", x: idx.map((i) => cov.x[i]), y: idx.map((i) => cov.y[i]),
        marker: { size: 3, color: REASON_COLOURS[r % REASON_COLOURS.length] }, name: `planned: ${reason} (${all.length})`,
        hoverinfo: "skip" });
    });
    if (cov.scanned) {
      const covered = cov.reasons.indexOf("covered");
      const miss = cov.scanned.map((s, i) => (!s && cov.planned[i] === covered ? i : -1)).filter((i) => i >= 0);
      traces.push({ type: "scatter", mode: "markers", x: miss.map((i) => cov.x[i]), y: miss.map((i) => cov.y[i]),
        marker: { size: 5, symbol: "x", color: "black" }, name: `planned covered, not seen by the scan (${miss.length})` });
    }
    Plotly.react("coverage-plot", traces, { margin: { t: 30 }, title: { text: `coverage map: planned ${pct(cov.planned_coverage)}` +
      (cov.scanned_coverage != null ? `, scanned ${pct(cov.scanned_coverage)}` : ""), font: { size: 13 } },
      xaxis: { title: { text: "x in the part [m]" } }, yaxis: { title: { text: "y in the part [m]" }, scaleanchor: "x" },
      legend: { orientation: "h", y: -0.2 } }, PLOT_CONFIG);
  } catch (e) { showError(e); }
  try {
    const cl = await api(`/api/tasks/${id}/cloud`);
    showVerdict(cl.inspection);
    showPartVerdict(t, cl.inspection);
    Plotly.react("cloud-plot", cloudTraces(cl),
      { margin: { t: 30, l: 0, r: 0, b: 0 }, title: { text: (cl.deviation_mm ? "deviation from the nominal part: " :
        "point cloud: ") + `${cl.shown.toLocaleString()} of ${(cl.total || 0).toLocaleString()} points shown`,
        font: { size: 13 } }, scene: M_AXES, legend: { orientation: "h", y: -0.05 } },
      PLOT_CONFIG);
    const L = cl.links || {};
    const links = $("links");
    links.replaceChildren();
    const add = (href, text, path) => {
      const el = document.createElement(href ? "a" : "span");
      if (href) el.href = href;
      el.textContent = href ? text : `${text}: ${path}`;
      links.append(el, document.createTextNode("  ·  "));
    };
    if (L.ply || L.ply_path) add(L.ply, "point cloud (PLY)", L.ply_path);
    if (L.recording || L.recording_path) add(L.recording, "recording (MCAP)", L.recording_path);
    if (L.audit) {
      const a = document.createElement("a");
      a.href = "#"; a.textContent = "audit"; a.dataset.testid = "audit-link";
      a.addEventListener("click", (ev) => { ev.preventDefault(); loadAudit(); });
      links.append(a);
    }
  } catch (e) { if (t.has_cloud) showError(e); }
}

// --- the verdict on the part ------------------------------------------------------------------
// the cloud coloured by deviation (mm, blue below the nominal, red above, saturated at three
// tolerances, as the report's deviation.png; grey: not inspected) and each defect circled
function cloudTraces(cl) {
  const dev = cl.deviation_mm;
  if (!dev) {
    return [{ type: "scatter3d", mode: "markers", x: cl.points[0], y: cl.points[1], z: cl.points[2],
      marker: { size: 1.2, color: cl.points[2], colorscale: "Viridis" }, hoverinfo: "skip", name: "cloud" }];
  }
  const insp = cl.inspection || {};
  const lim = 3 * 1000 * (insp.tolerance_m || 0.0003);
  const pick = (ok) => dev.map((v, i) => (ok(v) ? i : -1)).filter((i) => i >= 0);
  const seen = pick((v) => v !== null), unseen = pick((v) => v === null);
  const at = (idx, k) => idx.map((i) => cl.points[k][i]);
  const traces = [{ type: "scatter3d", mode: "markers", x: at(seen, 0), y: at(seen, 1), z: at(seen, 2),
    marker: { size: 1.2, color: seen.map((i) => dev[i]), colorscale: "RdBu", reversescale: true, cmin: -lim, cmax: lim,
      colorbar: { title: { text: "deviation [mm]" }, thickness: 12 } }, hoverinfo: "skip", name: "inspected" }];
  if (unseen.length) {
    traces.push({ type: "scatter3d", mode: "markers", x: at(unseen, 0), y: at(unseen, 1), z: at(unseen, 2),
      marker: { size: 1, color: "#8c8c8c" }, hoverinfo: "skip", name: "not inspected" });
  }
  const defects = insp.defects || [];
  if (defects.length) {
    traces.push({ type: "scatter3d", mode: "markers+text", x: defects.map((d) => d.center_W[0]),
      y: defects.map((d) => d.center_W[1]), z: defects.map((d) => d.center_W[2]),
      text: defects.map((d, k) => `${k + 1}: ${d.kind} ${fmt(Math.abs(d.peak_deviation_m) * 1000, 2, "mm")}`),
      marker: { size: 14, symbol: "circle-open", color: "black", line: { width: 2 } }, name: "defects" });
  }
  return traces;
}

// the part passes when the scan covered what the task requires and, once inspected, the inspection passed
function showPartVerdict(t, insp) {
  const el = $("part-verdict"), q = t.quality || {};
  const scan = ui.detail && ui.detail.task_id === t.task_id ? ui.detail.scan : null;
  const need = scan ? scan.required_coverage : null;
  const reasons = [];
  let verdict = "pass";
  if (q.coverage == null || need == null) {
    verdict = "undetermined";
    reasons.push("coverage against the task's requirement unknown");
  } else if (q.coverage + 1e-12 < need) {
    verdict = "fail";
    reasons.push(`coverage ${pct(q.coverage)} below the required ${pct(need)}`);
  } else reasons.push(`coverage ${pct(q.coverage)} ≥ required ${pct(need)}`);
  const iv = insp ? insp.verdict : t.verdict;
  if (iv) {
    reasons.push(`inspection ${iv}`);
    if (iv === "fail") verdict = "fail";
    else if (iv !== "pass" && verdict === "pass") verdict = "undetermined";
  }
  el.dataset.verdict = verdict;
  el.textContent = `Part: ${verdict.toUpperCase()} · ${reasons.join(" · ")}`;
}

function showVerdict(insp) {
  const p = $("verdict"), table = $("inspection");
  p.hidden = table.hidden = !insp;
  if (!insp) return;
  const n = (insp.defects || []).length;
  const badHoles = (insp.holes || []).filter((h) => h.status !== "ok");
  p.dataset.verdict = insp.verdict || "";
  p.textContent = `verdict: ${insp.verdict}` + (insp.verdict === "fail" ? ` (${n} defect${n === 1 ? "" : "s"})` : "") +
    (badHoles.length ? ` · holes: ${badHoles.map((h) => `${h.name} ${h.status.replace("_", " ")}` +
      (h.position_error_m != null ? ` by ${fmt(h.position_error_m * 1000, 2, "mm")}` : "")).join(", ")}` : "") +
    ` · ${pct(insp.inspected)} of the region inspected, the rest not inspected (never passed)` +
    (insp.tolerance_m ? ` · tolerance ±${fmt(insp.tolerance_m * 1000, 2, "mm")}` : "") +
    ((insp.findings || []).length ? ` · ${insp.findings.join("; ")}` : "");
  const head = document.createElement("tr");
  head.innerHTML = "<th>face group</th><th>verdict</th><th>inspected</th><th>defects</th><th>out of tolerance</th>";
  const rows = (insp.groups || []).map((g) => {
    const tr = document.createElement("tr");
    [g.name, g.verdict, pct(g.inspected), g.defects ?? "–", pct(g.out_of_tolerance)].forEach((v) => {
      const td = document.createElement("td");
      td.textContent = v;
      tr.append(td);
    });
    return tr;
  });
  table.replaceChildren(head, ...rows);
}

// --- boot ------------------------------------------------------------------------------------
(async () => {
  try { await start(); } catch (e) { showLogin(); }
})();
