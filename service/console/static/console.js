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

const stats = window.consoleStats = { update_latency_ms: [] };
const ui = { tasks: new Map(), current: null, detail: null, candidate: null, part: null, ws: null, retry: 0,
             me: null, shownAfter: null, detailKey: null };

function fmt(v, digits = 2, unit = "") {
  if (v === null || v === undefined || Number.isNaN(v)) return "–";
  return `${Number(v).toFixed(digits)}${unit ? " " + unit : ""}`;
}
function pct(v) { return v === null || v === undefined ? "–" : `${(100 * v).toFixed(1)} %`; }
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
    showLink(ev.link); showAlive(ev.alive); showRobot(ev.robot);
    renderTasks();
    if (ui.current) refreshDetail(true);
  } else if (ev.type === "task") {
    if (ev.stamp_ns) {   // the message's age when the page has it (the sender's clock; the cell's hosts are synchronised)
      stats.update_latency_ms.push([Date.now() - ev.stamp_ns / 1e6, ev.task.state]);
      if (stats.update_latency_ms.length > 1000) stats.update_latency_ms.shift();
    }
    ui.tasks.set(ev.task.task_id, ev.task);
    renderTasks();
    if (ev.task.task_id === ui.current) refreshDetail(false);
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
  $("robot").textContent = r ? `robot ${r.state}${r.state === "executing" ? " " + pct(r.progress) : ""}` : "";
}

function renderTasks() {
  const list = $("task-list");
  list.replaceChildren();
  const tasks = [...ui.tasks.values()].sort((a, b) => (b.updated_ns || 0) - (a.updated_ns || 0));
  $("no-tasks").hidden = tasks.length > 0;
  for (const t of tasks) {
    const li = document.createElement("li");
    li.dataset.taskId = t.task_id;
    li.dataset.state = t.state;
    li.className = t.task_id === ui.current ? "current" : "";
    li.innerHTML = `<span class="state ${t.state}"></span><div class="id"></div><div class="muted line"></div>`;
    li.querySelector(".state").textContent = t.state.replace("_", " ");
    li.querySelector(".id").textContent = t.task_id;
    li.querySelector(".line").textContent = taskLine(t);
    li.addEventListener("click", () => openTask(t.task_id));
    list.append(li);
  }
  if (!ui.current && tasks.length) openTask(tasks[0].task_id);
}
function taskLine(t) {
  switch (t.state) {
    case "planning": return t.generation != null ? `generation ${t.generation}/${t.generations}` +
      (t.best ? `, fastest ${fmt(t.best[0])} s` : "") : `${t.stage} (${fmt((t.elapsed_ms || 0) / 1000, 1)} s)`;
    case "front_ready": return `${t.candidates} candidates, recommended ${t.recommended}`;
    case "selected": return `candidate ${t.candidate} by ${t.operator || "?"}`;
    case "executing": return `candidate ${t.candidate} by ${t.operator || "?"}: ${pct(t.progress)}`;
    case "done": return t.quality ? `coverage ${pct(t.quality.coverage)}` : "scanned";
    case "failed": case "fault": case "refused": return `${t.code || ""} ${t.message || ""}`.trim();
    default: return "";
  }
}

// --- a task ----------------------------------------------------------------------------------
function openTask(taskId) {
  if (ui.current !== taskId) { ui.candidate = null; ui.detail = null; ui.shownAfter = null; ui.detailKey = null; }
  ui.current = taskId;
  renderTasks();
  refreshDetail(true);
}

async function refreshDetail(force) {
  const t = ui.tasks.get(ui.current);
  if (!t) return;
  $("detail").hidden = false;
  $("task-title").textContent = t.task_id;
  $("task-state").innerHTML = "";
  const st = document.createElement("span");
  st.className = `state ${t.state}`; st.textContent = STATE_TEXT[t.state] || t.state;
  $("task-state").append(st);
  showPlanning(t); showSelection(t); showRun(t);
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
  if (!on) return;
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
  for (const b of document.querySelectorAll("[data-policy], #select-button")) b.disabled = t.state !== "front_ready";
}

function showRun(t) {
  const on = ["executing", "executed", "done", "fault"].includes(t.state) && t.trajectory_id;
  $("run-view").hidden = !on;
  if (!on) return;
  $("run-progress").value = t.progress || (t.state === "done" || t.state === "executed" ? 1 : 0);
  $("run-text").textContent = t.state === "executing" ? `${pct(t.progress)} of trajectory ${t.trajectory_id}` :
    t.state === "fault" ? `fault: ${t.message || ""}` : "trajectory executed";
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
  Plotly.react("front-plot", traces, layout, { responsive: true, displaylogo: false });
  const plot = $("front-plot");
  plot.removeAllListeners && plot.removeAllListeners("plotly_click");
  plot.on("plotly_click", (ev) => {
    const p = ev.points.find((q) => q.customdata !== undefined);
    if (p) showCandidate(p.customdata);
  });
  if (ui.candidate == null) showCandidate(d.candidate != null ? d.candidate : d.recommended);   // the chosen one, once chosen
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
  Plotly.react("joint-plot", traces, layout, { responsive: true, displaylogo: false });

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
  ], { margin: { t: 10, l: 0, r: 0, b: 0 }, scene: { aspectmode: "data" }, legend: { orientation: "h" } },
  { responsive: true, displaylogo: false });
}

// --- selecting -------------------------------------------------------------------------------
$("select-button").addEventListener("click", () => {
  const d = ui.detail, c = d && d.candidates_detail[ui.candidate];
  if (!c) return;
  $("confirm-text").textContent = `Send candidate ${c.index} of task ${d.task_id} to the robot as ${ui.me.operator}? ` +
    `It takes ${fmt(c.time_s)} s; the arm moves as soon as the robot accepts it.`;
  $("confirm").returnValue = "";
  $("confirm").showModal();
});
$("confirm").addEventListener("close", async () => {
  if ($("confirm").returnValue !== "send") return;
  const d = ui.detail, index = ui.candidate;
  showError(null);
  try {
    const ack = await post(`/api/tasks/${encodeURIComponent(d.task_id)}/select`, { candidate: index });
    const t = ui.tasks.get(d.task_id);
    if (t) { t.ack = ack; t.candidate = ack.candidate; t.operator = ack.operator; showSelection(t); }
  } catch (e) { showError(e); }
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
  try {
    const cov = await api(`/api/tasks/${id}/coverage`);
    const traces = [];
    cov.reasons.forEach((reason, r) => {
      const idx = cov.planned.map((s, i) => (s === r ? i : -1)).filter((i) => i >= 0);
      if (idx.length) traces.push({ type: "scattergl", mode: "markers", x: idx.map((i) => cov.x[i]), y: idx.map((i) => cov.y[i]),
        marker: { size: 3, color: REASON_COLOURS[r % REASON_COLOURS.length] }, name: `planned: ${reason}` });
    });
    if (cov.scanned) {
      const covered = cov.reasons.indexOf("covered");
      const miss = cov.scanned.map((s, i) => (!s && cov.planned[i] === covered ? i : -1)).filter((i) => i >= 0);
      traces.push({ type: "scattergl", mode: "markers", x: miss.map((i) => cov.x[i]), y: miss.map((i) => cov.y[i]),
        marker: { size: 5, symbol: "x", color: "black" }, name: `planned covered, not seen by the scan (${miss.length})` });
    }
    Plotly.react("coverage-plot", traces, { margin: { t: 30 }, title: { text: `coverage map: planned ${pct(cov.planned_coverage)}` +
      (cov.scanned_coverage != null ? `, scanned ${pct(cov.scanned_coverage)}` : ""), font: { size: 13 } },
      xaxis: { title: { text: "x in the part [m]" } }, yaxis: { title: { text: "y in the part [m]" }, scaleanchor: "x" },
      legend: { orientation: "h", y: -0.2 } }, { responsive: true, displaylogo: false });
  } catch (e) { showError(e); }
  try {
    const cl = await api(`/api/tasks/${id}/cloud`);
    showVerdict(cl.inspection);
    Plotly.react("cloud-plot", cloudTraces(cl),
      { margin: { t: 30, l: 0, r: 0, b: 0 }, title: { text: (cl.deviation_mm ? "deviation from the nominal part: " :
        "point cloud: ") + `${cl.shown.toLocaleString()} of ${(cl.total || 0).toLocaleString()} points shown`,
        font: { size: 13 } }, scene: { aspectmode: "data" }, legend: { orientation: "h", y: -0.05 } },
      { responsive: true, displaylogo: false });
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
      a.addEventListener("click", async (ev) => {
        ev.preventDefault();
        try {
          const r = await api(L.audit);
          $("audit").hidden = false; $("audit").textContent = r.text;
        } catch (e) { showError(e); }
      });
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
