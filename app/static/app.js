// The operator page: plain JavaScript against the HTTP API (no build step).
"use strict";

const $ = (id) => document.getElementById(id);
const state = { plan: null, source: null, series: [], session: null, driver: null,
  queue: [], sequence: null, seqSource: null, restored: false };
const MAX_TASKS = 8;

function fmt(v, digits = 3) {
  return v === null || v === undefined || Number.isNaN(v) ? "-" : Number(v).toFixed(digits);
}

function showMessage(text) { $("message").textContent = text || ""; }

async function api(method, path, body) {
  const headers = { "Content-Type": "application/json" };
  const token = $("token").value.trim();
  if (token) headers["Authorization"] = "Bearer " + token;
  const res = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  let data = null;
  try { data = await res.json(); } catch (e) { data = null; }
  if (!res.ok) {
    const detail = data && data.detail ? data.detail : res.status + " " + res.statusText;
    throw new Error(typeof detail === "string" ? detail : JSON.stringify(detail));
  }
  return data;
}

const TARGET_FIELDS = ["target-x", "target-y", "target-yaw", "alpha"];

// What the target fields hold now (to tell later whether the operator typed meanwhile).
function targetFieldValues() {
  return Object.fromEntries(TARGET_FIELDS.map((id) => [id, $(id).value]));
}

// Show the session's target in the fields. With `unlessChangedFrom` (the fields' values when a
// request was sent), a field the operator has typed into since keeps what was typed: the
// server's answer to the earlier request must not overwrite it.
function setTargetFields(t, unlessChangedFrom) {
  const text = {
    "target-x": fmt(t.x, 3),
    "target-y": fmt(t.y, 3),
    "target-yaw": fmt((t.yaw * 180) / Math.PI, 1),
    alpha: Number(t.alpha).toPrecision(3),
  };
  for (const id of TARGET_FIELDS) {
    if (unlessChangedFrom && $(id).value !== unlessChangedFrom[id]) continue;
    $(id).value = text[id];
    if (id === "alpha") $("alpha-slider").value = Math.log10(t.alpha);
  }
}

async function loadSession() {
  const s = await api("GET", "/api/session");
  state.session = s;
  const scenes = await api("GET", "/api/scenes");
  const sel = $("scene");
  sel.innerHTML = "";
  for (const e of scenes.scenes) {
    const o = document.createElement("option");
    o.value = e.name; o.textContent = e.name + " (" + e.kind + ")"; o.selected = e.current;
    sel.appendChild(o);
  }
  if (s.scene) {
    const r = s.scene.place_region;
    $("scene-info").textContent = s.scene.name + ": place region x " + fmt(r.min[0]) + ".." +
      fmt(r.max[0]) + ", y " + fmt(r.min[1]) + ".." + fmt(r.max[1]) + " m; " +
      s.scene.n_object_points + " object points" +
      (s.scene.camera_pose_correction ? "; camera pose corrected: " +
        s.scene.camera_pose_correction.message : "");
  }
  showObjects(s.scene);
  setTargetFields(s.target);
  $("method").value = s.method;
  $("status").textContent = "connected; grasp model: " + s.model;
  if (s.viser) {
    const host = window.location.hostname || s.viser.host;
    const url = window.location.protocol + "//" + host + ":" + s.viser.port + "/";
    $("viser").src = url; $("viser-link").href = url;
  } else {
    $("view").hidden = true;
  }
  showDriver(s.driver);
  if (s.latest_plan) await showPlan(s.latest_plan);
  // On the page's first load, the latest sequence (its queue and results) comes back.
  const restore = !state.restored && s.latest_sequence;
  state.restored = true;
  if (restore) {
    const q = await api("GET", "/api/sequences/" + s.latest_sequence);
    if (s.scene && q.scene === s.scene.name) {
      state.queue = q.request.tasks; $("order").value = q.request.order;
      showSequence(q);
      if (q.status === "queued" || q.status === "running") followSequence(q.id);
      return;
    }
  }
  showQueue();
}

function showObjects(scene) {
  const body = $("objects").querySelector("tbody");
  body.innerHTML = "";
  if (!scene || !scene.objects) return;
  const pick = scene.pick ? scene.pick.index : null;
  for (const o of scene.objects) {
    const tr = document.createElement("tr");
    tr.dataset.index = o.index;
    if (o.index === pick) tr.className = "pick";
    const radio = document.createElement("input");
    radio.type = "radio"; radio.name = "pick"; radio.checked = o.index === pick;
    radio.setAttribute("aria-label", "pick object " + o.index);
    radio.addEventListener("change", () => choosePick(o.index));
    const cells = [o.index, o.extent.map((v) => (100 * v).toFixed(1)).join(" x "),
      o.centroid.map((v) => fmt(v, 3)).join(", "), o.n_points];
    const td0 = document.createElement("td"); td0.appendChild(radio); tr.appendChild(td0);
    for (const c of cells) { const td = document.createElement("td"); td.textContent = c; tr.appendChild(td); }
    body.appendChild(tr);
  }
}

async function choosePick(index) {
  showMessage("");
  try {
    await api("PUT", "/api/session/pick", { index });
    await loadSession();
  } catch (e) { showMessage(e.message); await loadSession(); }
}

// The pick may change in the 3-D view (a click on an object): follow the session.
async function followSession() {
  try {
    const s = await api("GET", "/api/session");
    const was = state.session && state.session.scene;
    const now = s.scene;
    if (!was || !now || was.name !== now.name) { await loadSession(); return; }
    const changed = JSON.stringify(was.pick) !== JSON.stringify(now.pick);
    const editing = [...TARGET_FIELDS, "method"]
      .includes(document.activeElement && document.activeElement.id);
    const t = s.target, w = state.session && state.session.target;
    if (!editing && (!w || t.x !== w.x || t.y !== w.y || t.yaw !== w.yaw || t.alpha !== w.alpha)) {
      setTargetFields(t);  // set in the 3-D view (the gizmo, the alpha slider)
    }
    if (!editing && s.method && $("method").value !== s.method) $("method").value = s.method;
    state.session = { ...state.session, ...s };
    if (changed) { showObjects(now); updateButtons(); }
  } catch (e) { /* the next poll tries again */ }
}

function readTarget() {
  const t = {
    x: parseFloat($("target-x").value), y: parseFloat($("target-y").value),
    yaw: (parseFloat($("target-yaw").value) * Math.PI) / 180,
  };
  for (const k of ["x", "y", "yaw"]) {
    if (!Number.isFinite(t[k])) throw new Error("target " + k + ": enter a number");
  }
  return t;
}

function readAlpha() {
  const a = parseFloat($("alpha").value);
  if (!Number.isFinite(a) || a <= 0) throw new Error("alpha: must be a number > 0");
  return a;
}

async function setTarget() {
  showMessage("");
  try {
    const sent = targetFieldValues();
    const t = await api("PUT", "/api/session/target", { ...readTarget(), alpha: readAlpha() });
    setTargetFields(t, sent);
  } catch (e) { showMessage(e.message); }
}

function showIterate(planId, ev) {
  $("it-plan").textContent = planId;
  $("it-stage").textContent = ev.stage;
  $("it-iteration").textContent = ev.iteration;
  $("it-cost").textContent = fmt(ev.best_cost);
  $("it-F").textContent = fmt(ev.best_F);
  $("it-H").textContent = fmt(ev.best_H);
  $("it-violation").textContent = fmt(ev.best_violation, 4);
  $("it-feasible").textContent = ev.n_feasible + " / " + ev.n_starts;
  $("it-elapsed").textContent = fmt(ev.elapsed_s, 1) + " s";
  state.series.push(ev);
  drawPlot();
}

function drawPlot() {
  const c = $("plot"), g = c.getContext("2d");
  g.clearRect(0, 0, c.width, c.height);
  const s = state.series;
  if (s.length < 1) return;
  const costs = s.map((e) => e.best_cost).filter((v) => v !== null);
  const lo = Math.min(...costs), hi = Math.max(...costs);
  const X = (i) => 30 + (i / Math.max(1, s.length - 1)) * (c.width - 40);
  const line = (key, color, scale) => {
    g.strokeStyle = color; g.lineWidth = 2; g.beginPath();
    s.forEach((e, i) => {
      const v = e[key]; if (v === null) return;
      const y = c.height - 10 - scale(v) * (c.height - 20);
      if (i === 0) g.moveTo(X(i), y); else g.lineTo(X(i), y);
    });
    g.stroke();
  };
  line("best_cost", "#d62728", (v) => (hi > lo ? (v - lo) / (hi - lo) : 0.5));
  line("best_F", "#1f77b4", (v) => v);
  line("best_H", "#2ca02c", (v) => v);
  g.fillStyle = "#333"; g.font = "11px sans-serif";
  g.fillText("cost", 2, 12); g.fillStyle = "#1f77b4"; g.fillText("F", 2, 26);
  g.fillStyle = "#2ca02c"; g.fillText("H", 2, 40);
}

// Why there is no plan: the binding constraint of the best start, its value and what the
// operator can change (the result's typed infeasibility field); a restored near miss says so.
// The grasp's open hand: straight (flex 0) or spread (the fingers opened outward, for an object
// that does not fit between straight fingers).
function openHandText(r) {
  if (!r.grasp || r.grasp.open_flex === undefined) return "";
  const f = r.grasp.open_flex;
  return "<br>open hand " + (f < 0 ? "spread (" + fmt(f, 2) + " rad)" : "straight");
}

function whyText(r) {
  const why = r.infeasibility;
  if (why) {
    const value = why.unit === "m" ? fmt(why.value * 1000, 1) + " mm" : fmt(why.value) + " rad";
    const remedies = { lower_alpha: "a lower alpha", target_elsewhere: "a target elsewhere",
      another_pick: "another pick" };
    return '<br><span class="bad">why:</span> <b>' + why.constraint + "</b> violated by " + value +
      " at the " + why.at + (why.remedies.length ? "; try " +
      why.remedies.map((k) => remedies[k] || k).join(", or ") : "");
  }
  if (r.restored) return '<br><span class="muted">a near miss, restored to a feasible plan</span>';
  return r.reason ? "<br>" + r.reason : "";
}

// What the operator should know about a feasible plan (the result's typed cautions), e.g. a
// grasp the model rates low: such grasps often slip, so the simulation matters.
function cautionText(r) {
  return (r.cautions || []).map((c) => '<br><span class="warn">caution:</span> ' +
    c.message.replace(/&/g, "&amp;").replace(/</g, "&lt;")).join("");
}

// Every button is enabled only when its action is allowed now: one place decides.
function updateButtons() {
  const p = state.plan, d = state.driver, q = state.sequence;
  const sequencing = Boolean(state.seqSource) || Boolean(q && (q.status === "queued" || q.status === "running"));
  const planning = sequencing || Boolean(state.source) || Boolean(p && (p.status === "queued" || p.status === "running"));
  const sim = p ? p.simulation : null;
  const simulating = Boolean(sim && (sim.status === "queued" || sim.status === "running"));
  const committing = Boolean(d && d.commit && d.commit.status === "running");
  const scene = state.session && state.session.scene;
  const simulatedScene = !scene || scene.simulated !== false;
  $("plan").disabled = planning;
  $("cancel").disabled = !planning;
  $("load-scene").disabled = planning;
  $("simulate").disabled = planning || simulating || !p || p.status !== "done" ||
    !(p.motion && p.motion.available) || !simulatedScene;
  $("commit").disabled = planning || simulating || committing || !sim || sim.success !== true ||
    sim.digest !== p.digest || Boolean(d && d.needs_acknowledgement);
  // The sequence: planned from the queue, simulated whole, committed only after that exact
  // sequence (its content hash) passed the simulation.
  const qsim = q ? q.simulation : null;
  const qsimulating = Boolean(qsim && (qsim.status === "queued" || qsim.status === "running"));
  $("add-task").disabled = sequencing || state.queue.length >= MAX_TASKS || !(scene && scene.pick);
  $("plan-sequence").disabled = planning || simulating || qsimulating || state.queue.length === 0;
  $("cancel-sequence").disabled = !sequencing;
  $("simulate-sequence").disabled = planning || simulating || qsimulating || !q ||
    q.status !== "done" || !q.feasible || !simulatedScene;
  $("commit-sequence").disabled = planning || simulating || qsimulating || committing || !qsim ||
    qsim.success !== true || qsim.digest !== q.digest || Boolean(d && d.needs_acknowledgement);
}

function showResult(p) {
  const div = $("result");
  if (!p) { div.textContent = "no plan yet"; return; }
  if (p.status !== "done" || !p.result) {
    div.innerHTML = "plan " + p.id + ": <b>" + p.status + "</b> " + (p.error || "");
    updateButtons();
    return;
  }
  const r = p.result;
  const verdict = r.feasible ? '<span class="ok">feasible</span>' : '<span class="bad">infeasible</span>';
  div.innerHTML = "plan " + p.id + ": " + verdict + " (" + r.method + "), F " + fmt(r.p_grasp) +
    ", H " + fmt(r.p_place) + ", " + r.iterations + " iterates, " + fmt(r.time_s, 1) + " s<br>" +
    "placement x " + fmt(r.x_p[0]) + ", y " + fmt(r.x_p[1]) + ", yaw " +
    fmt((r.x_p[2] * 180) / Math.PI, 1) + " deg" + openHandText(r) + whyText(r) + cautionText(r) +
    (p.motion && !p.motion.available ? "<br>" + p.motion.reason : "") +
    (p.motion && p.motion.time_s !== undefined ? "<br>" + motionText(p.motion) : "") +
    (p.digest ? '<br><span class="muted">content sha256 ' + p.digest.slice(0, 16) + "</span>" : "");
  div.className = "";
  showSimulation(p);
}

function motionText(m) {
  const how = Object.entries(m.methods || {}).map(([k, v]) => k + " " + v).join(", ");
  return "motion built in " + fmt(m.time_s, 2) + " s" + (how ? " (" + how + ")" : "") +
    (m.duration_s ? ", " + fmt(m.duration_s, 1) + " s long" : "") +
    (m.careful ? ", carried carefully (half speed)" : "") +
    (m.alternative ? "; " + m.note : "");
}

function showMotion(ev) {
  if (ev.status === "building") $("result").textContent = "building the motion ...";
  else $("result").textContent = ev.ok ? motionText(ev) : "no motion (" + ev.failed_phase + ")";
}

function showSimulation(p) {
  const sim = p.simulation, div = $("simulation");
  if (!sim) { div.textContent = ""; updateButtons(); return; }
  if (sim.status === "queued" || sim.status === "running") {
    div.textContent = "simulating in SAPIEN (" + sim.status + ") ...";
    updateButtons();
    return;
  }
  div.innerHTML = "simulation: " + (sim.success ? '<span class="ok">success</span>' : '<span class="bad">failed</span>') +
    (sim.reason && sim.reason !== "success" ? " " + sim.reason : "");
  const contacts = (sim.outcome && sim.outcome.contacts) || [];
  if (!sim.success && contacts.length) {
    const ul = document.createElement("ul");
    ul.id = "contacts";
    for (const c of contacts) {
      const li = document.createElement("li");
      li.textContent = c.text + (c.kind === "held_object" ? " (the carried object)" : "");
      ul.appendChild(li);
    }
    div.appendChild(ul);
  }
  updateButtons();
}

async function showPlan(id) {
  const p = await api("GET", "/api/plans/" + id);
  state.plan = p;
  showResult(p);
  return p;
}

function followPlan(id) {
  if (state.source) state.source.close();
  state.series = [];
  const src = new EventSource("/api/plans/" + id + "/events");
  state.source = src;
  state.plan = { id, status: "running" };
  updateButtons();
  $("result").textContent = "planning ..."; $("simulation").textContent = "";
  const end = async () => {
    src.close(); state.source = null;
    // A dropped event stream (a network hiccup, a busy server) ends the stream early: follow the
    // plan by polling until it has finished, so the page never stops at "running".
    const p = await poll(() => api("GET", "/api/plans/" + id),
      (d) => d.status !== "queued" && d.status !== "running", 500);
    state.plan = p; showResult(p);
    refreshHistory();
  };
  src.addEventListener("iterate", (m) => showIterate(id, JSON.parse(m.data)));
  src.addEventListener("motion", (m) => showMotion(JSON.parse(m.data)));
  src.addEventListener("result", end);
  src.addEventListener("cancelled", end);
  src.addEventListener("error", (m) => {
    if (m.data) showMessage(JSON.parse(m.data).detail);
    end();
  });
}

async function plan() {
  showMessage("");
  try {
    const body = { method: $("method").value, alpha: readAlpha(), target: readTarget() };
    const r = await api("POST", "/api/plans", body);
    followPlan(r.id);
  } catch (e) { showMessage(e.message); }
}

async function cancel() {
  if (!state.plan && !state.source) return;
  try {
    const s = await api("GET", "/api/session");
    if (s.latest_plan) await api("POST", "/api/plans/" + s.latest_plan + "/cancel");
  } catch (e) { showMessage(e.message); }
}

async function poll(fn, done, ms = 500) {
  for (;;) {
    const v = await fn();
    if (done(v)) return v;
    await new Promise((r) => setTimeout(r, ms));
  }
}

async function simulate() {
  showMessage("");
  const id = state.plan && state.plan.id; if (!id) return;
  try {
    await api("POST", "/api/plans/" + id + "/simulate");
    const p = await poll(() => showPlan(id), (p) => p.simulation && ["done", "failed"].includes(p.simulation.status));
    showSimulation(p); refreshHistory();
  } catch (e) { showMessage(e.message); }
}

// Commit (a plan's or a sequence's commit path) and follow the driver until it has run it.
async function commitAndFollow(path) {
  showMessage("");
  try {
    await api("POST", path);
    await poll(async () => { const d = await api("GET", "/api/driver"); showDriver(d); return d; },
      (d) => !d.commit || d.commit.status !== "running", 300);
    refreshHistory();
  } catch (e) {
    showMessage(e.message);
    if (/token/i.test(e.message)) $("token-label").hidden = false;
  }
}

async function commit() {
  const id = state.plan && state.plan.id; if (!id) return;
  await commitAndFollow("/api/plans/" + id + "/commit");
}

function showDriver(d) {
  state.driver = d;
  const pending = d.interrupted_commits || [];
  $("interrupted").hidden = pending.length === 0;
  $("acknowledge").hidden = pending.length === 0;
  $("interrupted").textContent = pending.map((c) =>
    "commit " + c.id + " of plan " + c.plan_id + " was interrupted (the server stopped; marked " +
    new Date(c.finished * 1000).toLocaleString() + "): the robot's state is unknown. " +
    "Check the robot, then acknowledge its state before anything else is committed.").join(" ");
  updateButtons();
  const c = d.commit;
  $("driver-progress").value = c ? c.progress : 0;
  $("driver").textContent = c ? "driver (" + d.driver + "): " + (c.kind || "plan") + " " +
    c.plan_id + " " + c.status +
    (c.kind === "sequence" && c.step !== null ? ", step " + (c.step + 1) + " of " + c.n_tasks +
      " (task " + c.task + ")" : "") +
    (c.phase ? ", phase " + c.phase : "") + (c.reason ? " — " + c.reason : "") : "driver (" + d.driver + ") idle";
}

async function acknowledgeDriver() {
  showMessage("");
  try {
    const d = await api("POST", "/api/driver/acknowledge");
    showDriver(d);
    const st = d.reported_state;
    if (st) {
      showMessage("robot state acknowledged: joints [" + st.q.map((v) => fmt(v, 2)).join(", ") +
        "] rad, gripper " + (st.gripper_closed ? "closed" : "open"));
    }
    if (state.plan) showResult(state.plan);
    refreshHistory();
  } catch (e) { showMessage(e.message); }
}

async function stopRobot() {
  try { showDriver(await api("POST", "/api/driver/stop")); } catch (e) { showMessage(e.message); }
}

async function loadScene() {
  showMessage("loading scene ...");
  try {
    await api("POST", "/api/session/scene", { name: $("scene").value });
    // The tasks of a sequence belong to a scene: a new scene starts with an empty queue.
    state.queue = []; state.sequence = null;
    showMessage(""); await loadSession();
  } catch (e) { showMessage(e.message); }
}

async function refreshHistory() {
  try {
    const h = await api("GET", "/api/history?limit=20");
    const body = $("history").querySelector("tbody");
    body.innerHTML = "";
    for (const p of h.plans) {
      const tr = document.createElement("tr");
      const cells = [new Date(p.created * 1000).toLocaleTimeString(), p.id, p.scene, p.method,
        Number(p.alpha).toPrecision(3), p.status, p.feasible === null ? "-" : p.feasible ? "yes" : "no",
        p.n_iterates, fmt(p.time_s, 1)];
      for (const c of cells) { const td = document.createElement("td"); td.textContent = c; tr.appendChild(td); }
      body.appendChild(tr);
    }
    const ul = $("history-runs"); ul.innerHTML = "";
    for (const s of h.simulations) {
      const li = document.createElement("li");
      const verdict = s.status === "done" ? (s.success ? "success" : "failed") : s.status;
      li.textContent = "simulation of " + (s.kind === "sequence" ? "sequence " : "") + s.plan_id + ": " + verdict + (s.reason && s.reason !== verdict ? " — " + s.reason : "");
      ul.appendChild(li);
    }
    for (const q of h.sequences || []) {
      const li = document.createElement("li");
      li.textContent = "sequence " + q.id + " (" + q.scene + ", " + q.n_tasks + " tasks, " +
        q.order_mode + "): " + q.status + (q.feasible === null ? "" : q.feasible ? ", feasible" : ", infeasible") +
        (q.planned_order ? ", order " + q.planned_order.join(" ") : "") + (q.reason ? " — " + q.reason : "");
      ul.appendChild(li);
    }
    for (const c of h.commits) {
      const li = document.createElement("li");
      li.textContent = "commit of " + (c.kind === "sequence" ? "sequence " : "") + c.plan_id + " (" + c.driver + "): " + c.status + (c.reason ? " — " + c.reason : "") +
        (c.status === "interrupted" ? (c.acknowledged ? " (robot state acknowledged " +
          new Date(c.acknowledged * 1000).toLocaleTimeString() + ")" : " (robot state not yet acknowledged)") : "");
      if (c.status === "interrupted") li.className = "bad";
      ul.appendChild(li);
    }
  } catch (e) { showMessage(e.message); }
}

// ------------------------------------------------------------------ sequences

// The queue: the tasks the operator added (the session's pick and the target fields at the
// time, the target made the session's so that the 3-D view's gizmo shows it and the server
// checks it against the scene first), each with its plan and simulation once the sequence ran.
async function addTask() {
  showMessage("");
  try {
    const scene = state.session && state.session.scene;
    if (!scene || !scene.pick) throw new Error("pick: choose the object to move first");
    if (state.queue.length >= MAX_TASKS) throw new Error("tasks: at most " + MAX_TASKS + " per sequence");
    const sent = targetFieldValues();
    const t = await api("PUT", "/api/session/target", { ...readTarget(), alpha: readAlpha() });
    setTargetFields(t, sent);
    state.session.target = t;
    state.queue.push({ pick: { index: scene.pick.index }, target: [t.x, t.y, t.yaw], alpha: t.alpha });
    state.sequence = null;
    showQueue();
  } catch (e) { showMessage(e.message); }
}

function removeTask(i) {
  state.queue.splice(i, 1);
  state.sequence = null;
  showQueue();
}

function cell(tr, text, cls) {
  const td = document.createElement("td");
  td.textContent = text;
  if (cls) td.className = cls;
  tr.appendChild(td);
  return td;
}

function showQueue() {
  const body = $("queue").querySelector("tbody");
  body.innerHTML = "";
  const q = state.sequence;
  const rows = q ? q.tasks : [];
  state.queue.forEach((task, i) => {
    const r = rows[i] || {};
    const tr = document.createElement("tr");
    tr.dataset.task = i;
    if (q && q.current && q.current.task === i) tr.className = "running";
    cell(tr, i);
    cell(tr, task.pick.index !== undefined ? "#" + task.pick.index : "near " +
      task.pick.point.map((v) => fmt(v, 2)).join(", "));
    cell(tr, fmt(task.target[0]) + ", " + fmt(task.target[1]));
    cell(tr, fmt((task.target[2] * 180) / Math.PI, 1));
    cell(tr, Number(task.alpha).toPrecision(3));
    cell(tr, r.step === undefined ? "-" : r.step);
    if (!r.planned) cell(tr, q && q.current && q.current.task === i ? "planning ..." : "-");
    else if (r.ok) cell(tr, "feasible", "ok");
    else cell(tr, r.feasible ? "no motion" : "infeasible", "bad").title = r.reason ||
      (r.motion && r.motion.reason) || "";
    const cautions = r.cautions || [];
    const f = cell(tr, r.planned ? fmt(r.p_grasp) : "-", cautions.length ? "warn" : undefined);
    if (cautions.length) f.title = cautions.map((c) => c.message).join("; ");
    cell(tr, r.planned ? fmt(r.p_place) : "-");
    const s = r.simulation;
    if (!s) cell(tr, "-");
    else cell(tr, s.success ? "success" : "failed", s.success ? "ok" : "bad").title = s.reason;
    const td = document.createElement("td");
    const b = document.createElement("button");
    b.textContent = "remove"; b.className = "remove";
    b.setAttribute("aria-label", "remove task " + i);
    b.disabled = Boolean(state.seqSource);
    b.addEventListener("click", () => removeTask(i));
    td.appendChild(b); tr.appendChild(td);
    body.appendChild(tr);
  });
  $("queue-empty").hidden = state.queue.length > 0;
  updateButtons();
}

function showSequence(q) {
  state.sequence = q;
  showQueue();
  const div = $("sequence-result");
  if (!q) { div.textContent = ""; return; }
  if (q.status !== "done") {
    div.innerHTML = "sequence " + q.id + ": <b>" + q.status + "</b> " + (q.error || "");
  } else {
    const verdict = q.feasible ? '<span class="ok">feasible</span>' :
      '<span class="bad">infeasible</span> (task ' + q.failed_task + " failed)";
    div.innerHTML = "sequence " + q.id + ": " + verdict + ", order " + q.order.join(" → ") +
      " (" + q.order_mode + "), " + fmt(q.time_s, 1) + " s" +
      (q.needed_order ? '<br><span class="bad">needs the order ' + q.needed_order.join(" → ") + "</span>" : "") +
      q.conflicts.map((c) => "<br>" + c).join("") +
      (q.digest ? '<br><span class="muted">content sha256 ' + q.digest.slice(0, 16) + "</span>" : "");
  }
  const sim = q.simulation, sd = $("sequence-simulation");
  if (!sim) sd.textContent = "";
  else if (sim.status === "queued" || sim.status === "running") {
    sd.textContent = "simulating the sequence in SAPIEN (" + sim.status + ") ...";
  } else {
    sd.innerHTML = "simulation: " + (sim.success ? '<span class="ok">success</span>' :
      '<span class="bad">failed</span> ' + sim.reason) +
      (sim.recorded_frames ? ' <span class="muted">(replayed in the 3-D view)</span>' : "");
  }
  updateButtons();
}

function followSequence(id) {
  if (state.seqSource) state.seqSource.close();
  state.series = [];
  const src = new EventSource("/api/sequences/" + id + "/events");
  state.seqSource = src;
  const q = { id, status: "running", tasks: [], current: null, simulation: null };
  state.sequence = q;
  showQueue();
  $("sequence-result").textContent = "planning the sequence ...";
  $("sequence-simulation").textContent = "";
  const end = async () => {
    src.close(); state.seqSource = null;
    const done = await poll(() => api("GET", "/api/sequences/" + id),
      (d) => d.status !== "queued" && d.status !== "running", 500);
    showSequence(done);
    refreshHistory();
  };
  src.addEventListener("sequence", (m) => {
    const d = JSON.parse(m.data);
    $("sequence-result").textContent = "planning in the order " + d.order.join(" → ") + " ...";
  });
  src.addEventListener("task_started", (m) => {
    const d = JSON.parse(m.data);
    q.current = { step: d.step, task: d.task }; state.series = [];
    showQueue();
  });
  src.addEventListener("iterate", (m) => {
    const d = JSON.parse(m.data);
    showIterate(id + " task " + d.task, d);
  });
  src.addEventListener("task_planned", (m) => {
    const d = JSON.parse(m.data);
    q.tasks[d.task] = d;
    showQueue();
  });
  src.addEventListener("result", end);
  src.addEventListener("cancelled", end);
  src.addEventListener("error", (m) => {
    if (m.data) showMessage(JSON.parse(m.data).detail);
    end();
  });
}

async function planSequence() {
  showMessage("");
  try {
    const r = await api("POST", "/api/sequences", { tasks: state.queue, order: $("order").value });
    followSequence(r.id);
  } catch (e) { showMessage(e.message); }
}

async function cancelSequence() {
  const q = state.sequence; if (!q) return;
  try { await api("POST", "/api/sequences/" + q.id + "/cancel"); } catch (e) { showMessage(e.message); }
}

async function simulateSequence() {
  showMessage("");
  const id = state.sequence && state.sequence.id; if (!id) return;
  try {
    await api("POST", "/api/sequences/" + id + "/simulate");
    state.sequence.simulation = { status: "queued" };
    showSequence(state.sequence);
    const q = await poll(() => api("GET", "/api/sequences/" + id),
      (d) => d.simulation && ["done", "failed"].includes(d.simulation.status));
    showSequence(q); refreshHistory();
  } catch (e) { showMessage(e.message); }
}

async function commitSequence() {
  const id = state.sequence && state.sequence.id; if (!id) return;
  await commitAndFollow("/api/sequences/" + id + "/commit");
}

$("add-task").addEventListener("click", addTask);
$("plan-sequence").addEventListener("click", planSequence);
$("cancel-sequence").addEventListener("click", cancelSequence);
$("simulate-sequence").addEventListener("click", simulateSequence);
$("commit-sequence").addEventListener("click", commitSequence);
$("order").addEventListener("change", () => { state.sequence = null; showQueue(); });

$("alpha-slider").addEventListener("input", () => {
  $("alpha").value = Math.pow(10, parseFloat($("alpha-slider").value)).toPrecision(3);
});
$("set-target").addEventListener("click", setTarget);
$("plan").addEventListener("click", plan);
$("cancel").addEventListener("click", cancel);
$("simulate").addEventListener("click", simulate);
$("commit").addEventListener("click", commit);
$("stop").addEventListener("click", stopRobot);
$("acknowledge").addEventListener("click", acknowledgeDriver);
$("load-scene").addEventListener("click", loadScene);
$("refresh-history").addEventListener("click", refreshHistory);

loadSession().then(refreshHistory).catch((e) => showMessage(e.message));
setInterval(followSession, 2000);
