// The page's controller: the set-up, the interaction loop over /v1/stream, the missions. docs/ui.md.
import { api, Stream, ServiceError, Unauthorized, token } from "./net.js";
import { sceneOf } from "./retained.js";
import { readTwinFile, tickAt, tickIndex, twinCounts, twinMarks } from "./twin.js";
import { drawBars, drawTimeline, drawTop, dialMoment, fromPx, scales, contactForces, jointTorques } from "./draw.js";

const $ = (id) => document.getElementById(id);
const SLIP_TOL = 1e-9;  // relative, as the traction study: ||f|| > (1 + tol) mu N slips
const MISSION_WINDOW = 8;  // mission steps in flight per stream
const SCHEME_CHUNK = 200;  // mission states per POST /v1/schemes

const S = {
  backends: [], criteria: [], robots: [],
  preset: "paper-4pcw",  // the preset chosen last (the robot unless an inline one is in use)
  desc: null,  // the full description of the robot in use (drawing, traction variants)
  inline: null,  // an inline description given by the user (or read from a URDF)
  steering: [], wrench: [120, -40, 10], twist: [0.5, 0, 0.1],
  primary: { stream: new Stream(), answer: null, error: null, ready: false, roundTrip: null },
  compare: { stream: new Stream(), answer: null, error: null, ready: false, roundTrip: null },
  scheme: null, schemeError: null,
  busy: false, dirty: false, since: null, latencies: [], parts: [], configGen: 0, configuring: true,
  mission: null,
  twin: null,  // a loaded run of the physics twin: {file, summary, run (its ticks, or null for a simulate.json)}
  twinStep: null,  // the twin's tick at the mission's step shown (twin.js tickAt), when a run of it is loaded
};
window.pcwUi = S;  // for the browser tests and the bench: the state and the measured latencies

// --- start-up and the token ------------------------------------------------------------------------
async function start() {
  try {
    const [backends, robots, missions] = await Promise.all([api.get("/v1/backends"), api.get("/v1/robots"), api.get("/v1/missions")]);
    S.backends = backends.backends.filter((b) => b.installed);
    S.criteria = [...new Set(S.backends.flatMap((b) => b.criteria))].sort();
    S.robots = robots.robots;
    fillSelects(backends.default_backend, backends.default_criterion, missions.missions);
    await chooseRobot(S.robots.some((r) => r.name === "paper-4pcw") ? "paper-4pcw" : S.robots[0].name);
  } catch (e) {
    if (e instanceof Unauthorized) return askToken(token.get() ? "that token was refused" : "");
    setConn("error", "cannot reach the service: " + e.message);
  }
}

function askToken(message) {
  $("token-error").textContent = message;
  $("token-input").value = "";
  setConn("error", "token needed");
  if (!$("token-dialog").open) $("token-dialog").showModal();
}

$("token-form").addEventListener("submit", (ev) => {
  ev.preventDefault();
  token.set($("token-input").value);
  $("token-dialog").close();
  start();
});

function setConn(state, text) {
  $("conn").dataset.state = state;
  $("conn").textContent = text;
}

function option(select, value, text, selected = false) {
  const o = document.createElement("option");
  o.value = value;
  o.textContent = text;
  o.selected = selected;
  select.appendChild(o);
}

function fillSelects(defBackend, defCriterion, missions) {
  const rs = $("robot-select");
  rs.replaceChildren();
  for (const r of S.robots) option(rs, r.name, `${r.name} (${r.wheels} PCWs)`);
  option(rs, "inline", "inline description (JSON)…");
  option(rs, "urdf", "URDF…");
  for (const [id, def] of [["criterion", defCriterion], ["cmp-criterion", "feasible_zone"]]) {
    const s = $(id);
    s.replaceChildren();
    if (id === "cmp-criterion") option(s, "", "(none)");
    for (const c of S.criteria) option(s, c, c, c === def);
  }
  fillBackends("backend", $("criterion").value, defBackend);
  fillBackends("cmp-backend", $("cmp-criterion").value, S.backends.some((b) => b.name === "clarabel") ? "clarabel" : defBackend);
  const ms = $("mission-select");
  ms.replaceChildren();
  for (const m of missions) option(ms, m.name, m.title);
}

function fillBackends(id, criterion, preferred) {
  const s = $(id);
  const keep = preferred || s.value;
  s.replaceChildren();
  const able = S.backends.filter((b) => !criterion || b.criteria.includes(criterion));
  for (const b of able) option(s, b.name, b.name, b.name === keep);
  if (!able.some((b) => b.name === keep) && able.length) s.value = able[0].name;
}

// --- the robot -----------------------------------------------------------------------------------------
async function chooseRobot(name) {
  S.configuring = true;
  $("robot-select").value = name;
  $("robot-inline").classList.toggle("hidden", name !== "inline");
  $("robot-urdf").classList.toggle("hidden", name !== "urdf");
  if (name === "inline" || name === "urdf") {
    if (!$("robot-json").value && S.desc) $("robot-json").value = JSON.stringify(S.desc, null, 1);
    if (name === "urdf" && !$("urdf-options").value && S.desc) {
      $("urdf-options").value = JSON.stringify({ motor: S.desc.motor, energy: S.desc.energy });
    }
    S.configuring = false;
    return;  // applied by their buttons
  }
  const detail = await api.get("/v1/robots/" + encodeURIComponent(name));
  S.preset = name;
  const { rest_limits, total_mass, ...desc } = detail;
  S.inline = null;
  useRobot(desc);
}

function useRobot(desc) {
  $("robot-error").textContent = "";
  const n = desc.wheels.length;
  S.desc = desc;
  if (S.steering.length !== n) S.steering = new Array(n).fill(0);
  buildSteeringInputs();
  if (!S.mission) alignCasters();
  reconfigure();
}

function robotRef() {
  const traction = $("traction").value;
  const base = S.inline || (S.mission ? S.desc : null);
  if (!traction) return base || S.preset;
  const desc = structuredClone(S.desc);
  desc.traction = { ...(desc.traction || {}), model: traction };
  if (traction === "circle") desc.traction.mu = Number($("mu").value);
  else delete desc.traction.mu;
  return desc;
}

function jointNames() {
  if (S.desc.joint_names) return S.desc.joint_names;
  return S.desc.wheels.flatMap((_, i) => [`rolling_${i + 1}`, `steering_${i + 1}`]);
}

$("robot-select").addEventListener("change", () => chooseRobot($("robot-select").value).catch((e) => { S.configuring = false; showRobotError(e); }));

$("robot-apply").addEventListener("click", () => {
  let desc;
  try {
    desc = JSON.parse($("robot-json").value);
  } catch (e) {
    return showRobotError(new ServiceError({ field: "robot", message: "not JSON: " + e.message }, 0));
  }
  if (!desc || typeof desc !== "object" || !Array.isArray(desc.wheels) || desc.wheels.some((w) => !w || typeof w !== "object")) {
    return showRobotError(new ServiceError({ field: "robot.wheels", message: "an inline robot needs a list of wheels (x, y, radius, offset)" }, 0));
  }
  S.inline = desc;
  S.desc = desc;
  useRobot(desc);
});

$("urdf-convert").addEventListener("click", async () => {
  let options = null;
  try {
    options = $("urdf-options").value.trim() ? JSON.parse($("urdf-options").value) : null;
  } catch (e) {
    return showRobotError(new ServiceError({ field: "options", message: "not JSON: " + e.message }, 0));
  }
  try {
    const r = await api.post("/v1/robots/urdf", { urdf: $("urdf-text").value, options });
    $("robot-json").value = JSON.stringify(r.robot, null, 1);
    S.inline = r.robot;
    useRobot(r.robot);
  } catch (e) {
    showRobotError(e);
  }
});

function showRobotError(e) {
  const field = e.field || (e.body && e.body.field);
  $("robot-error").textContent = field ? `${field}: ${e.body && e.body.errors ? e.body.errors[0].message : e.message}` : e.message;
  $("robot-error").dataset.field = field || "";
}

// --- the streams ---------------------------------------------------------------------------------------
async function reconfigure() {
  const gen = ++S.configGen;
  S.configuring = true;
  const robot = robotRef();
  const cfgs = [[S.primary, $("criterion").value, $("backend").value], [S.compare, $("cmp-criterion").value, $("cmp-backend").value]];
  setConn("connecting", "configuring…");
  await Promise.all(cfgs.map(async ([side, criterion, backend]) => {
    side.ready = false;
    side.answer = null;
    side.error = null;
    if (!criterion) { side.stream.close(); return; }
    try {
      // the primary's answers carry Scheme 1 at the same state (the stream's `baselines`): no request of its own
      await side.stream.configure({ robot, criterion, backend, ...(side === S.primary ? { baselines: ["scheme1"] } : {}) });
      side.ready = true;
    } catch (e) {
      side.error = e;
    }
  }));
  if (gen !== S.configGen) return;
  const err = S.primary.error;
  if (err && err.field && err.field.startsWith("robot")) {
    // the robot is refused: its error stays shown, and the page goes on with the last robot that worked
    const good = S.lastGood;
    if (good && good.desc !== S.desc) {
      Object.assign(S, { desc: good.desc, inline: good.inline, steering: [...good.steering] });
      buildSteeringInputs();
      await reconfigure();
    } else S.configuring = false;
    showRobotError(err);
    return;
  }
  S.configuring = false;
  if (S.primary.ready && !S.mission) S.lastGood = { desc: S.desc, inline: S.inline, steering: [...S.steering] };
  if (err instanceof Unauthorized || (err && !(err instanceof ServiceError))) setConn("error", "stream: " + err.message);
  else setConn("open", `stream open: ${$("criterion").value} / ${$("backend").value}`);
  render();
  if (S.primary.ready && !S.mission) changed();
}

const setUpChanged = () => (S.mission ? loadMission() : reconfigure());  // a mission is recomputed afresh
for (const id of ["criterion", "cmp-criterion"]) {
  $(id).addEventListener("change", () => {
    fillBackends(id === "criterion" ? "backend" : "cmp-backend", $(id).value);
    setUpChanged();
  });
}
for (const id of ["backend", "cmp-backend", "traction", "mu"]) $(id).addEventListener("change", setUpChanged);

// --- the interaction loop: at most one step in flight per stream, the latest input wins ----------------
function changed(at = performance.now()) {
  if (S.since === null) S.since = at;
  kick();  // the steps are sent first, then the input itself is drawn (the arrow, the dial, the wheel)
  render(false);
}

async function kick() {
  if (S.busy) { S.dirty = true; return; }
  if (!S.primary.ready || S.mission) return;
  S.busy = true;
  S.dirty = false;
  const since = S.since;
  S.since = null;
  const state = { steering: [...S.steering], twist: [...S.twist] };
  const wrench = [...S.wrench];
  const t0 = performance.now();
  const parts = { queued: t0 - (since === null ? t0 : since) };  // where an interaction's time goes (ms)
  const timed = (name, promise) => promise.then((a) => { parts[name] = performance.now() - t0; return a; });
  const [p, c] = await Promise.allSettled([
    S.primary.ready ? timed("primary", S.primary.stream.step(state, wrench)) : Promise.resolve(null),
    S.compare.ready ? timed("compare", S.compare.stream.step(state, wrench)) : Promise.resolve(null)]);
  const t1 = performance.now();
  for (const [side, r] of [[S.primary, p], [S.compare, c]]) {
    side.answer = r.status === "fulfilled" ? r.value : null;
    side.error = r.status === "rejected" ? r.reason : null;
  }
  S.scheme = S.primary.answer && S.primary.answer.baselines ? S.primary.answer.baselines.scheme1 : null;
  S.schemeError = S.primary.error;
  render();
  const t2 = performance.now();
  parts.render = t2 - t1;
  S.parts.push(parts);
  // User Timing marks for Chromium's performance panel and traces (docs/ui.md "Speed")
  performance.measure("pcw:answers", { start: t0, end: t1 });
  performance.measure("pcw:render", { start: t1, end: t2 });
  if (since !== null) {
    requestAnimationFrame(() => { parts.to_frame = performance.now() - since; });  // the frame that shows it
    performance.measure("pcw:interaction", { start: since, end: t2 });
    S.latencies.push(t2 - since);
    const sorted = [...S.latencies].sort((a, b) => a - b);
    $("footer").textContent = `interaction (input to answer drawn): last ${S.latencies.at(-1).toFixed(1)} ms, median ${sorted[sorted.length >> 1].toFixed(1)} ms over ${sorted.length}`;
  }
  S.busy = false;
  if (S.dirty) kick();
}

// --- the inputs ------------------------------------------------------------------------------------
const numberInputs = { fx: ["wrench", 0], fy: ["wrench", 1], mz: ["wrench", 2], vx: ["twist", 0], vy: ["twist", 1], wz: ["twist", 2] };
for (const [id, [key, k]] of Object.entries(numberInputs)) {
  $(id).addEventListener("input", (ev) => {
    const v = Number($(id).value);
    if ($(id).value === "" || !isFinite(v)) return;
    S[key][k] = v;
    changed(ev.timeStamp);
  });
}

function showInputs() {
  for (const [id, [key, k]] of Object.entries(numberInputs)) {
    if (document.activeElement !== $(id)) $(id).value = +S[key][k].toFixed(4);
  }
  S.steering.forEach((phi, i) => {
    const inp = $("phi-" + i);
    if (inp && document.activeElement !== inp) inp.value = +((phi * 180) / Math.PI).toFixed(2);
  });
}

function buildSteeringInputs() {
  const box = $("steering");
  box.replaceChildren();
  S.steering.forEach((_, i) => {
    const label = document.createElement("label");
    label.textContent = `φ${i + 1} `;
    const inp = document.createElement("input");
    inp.type = "number";
    inp.step = "5";
    inp.id = "phi-" + i;
    inp.addEventListener("input", (ev) => {
      const v = Number(inp.value);
      if (inp.value === "" || !isFinite(v)) return;
      S.steering[i] = (v * Math.PI) / 180;
      changed(ev.timeStamp);
    });
    label.appendChild(inp);
    box.appendChild(label);
  });
}

function alignCasters() {
  const [vx, vy, w] = S.twist;
  S.desc.wheels.forEach((wh, i) => {
    const px = vx - w * wh.y, py = vy + w * wh.x;
    if (Math.hypot(px, py) > 1e-9) S.steering[i] = Math.atan2(py, px);
  });
}

$("align").addEventListener("click", (ev) => { alignCasters(); changed(ev.timeStamp); });

// dragging in the top view: the wrench's tip, the m_z dial, a wheel (its steering angle)
let drag = null;
$("top").addEventListener("pointerdown", (ev) => {
  const kind = ev.target.dataset && ev.target.dataset.drag;
  if (!kind || S.mission) return;
  drag = { kind, wheel: Number(ev.target.dataset.wheel) };
  $("top").setPointerCapture(ev.pointerId);
  ev.preventDefault();
});
// Chromium delivers pointermove aligned to the next animation frame (a wait of up to a frame before the handler
// runs); pointerrawupdate, where the browser has it (secure contexts: localhost or https), as the input arrives
const POINTER_MOVE = "onpointerrawupdate" in window ? "pointerrawupdate" : "pointermove";
$("top").addEventListener(POINTER_MOVE, (ev) => {
  if (!drag || !S.view) return;
  const [x, y] = fromPx($("top"), S.view.scales, ev);
  const sc = S.view.scales;
  if (drag.kind === "wrench") {
    S.wrench[0] = Math.round((x / sc.wrench) * 10) / 10;
    S.wrench[1] = Math.round((y / sc.wrench) * 10) / 10;
  } else if (drag.kind === "dial") {
    S.wrench[2] = Math.round(dialMoment(sc, x, y) * 100) / 100;
  } else {
    const w = S.desc.wheels[drag.wheel];
    S.steering[drag.wheel] = Math.atan2(w.y - y, w.x - x);  // the wheel trails its axis: e = (p - c) / b
  }
  changed(ev.timeStamp);  // the input's own time (when the browser received it), not the handler's
});
const endDrag = () => { drag = null; };
$("top").addEventListener("pointerup", endDrag);
$("top").addEventListener("pointercancel", endDrag);

// --- drawing -----------------------------------------------------------------------------------------
function fmt(v, d = 3) {
  return v === null || v === undefined ? "–" : Math.abs(v) >= 1e4 ? v.toExponential(2) : v.toFixed(d);
}

/** One answer's card: its rows drawn into the cards' scene (retained.js: updated in place at each answer). */
function card(sc, parent, cls, title, a, err, ref) {
  const div = sc.el("div", { class: "card " + cls, "data-card": cls }, parent);
  sc.text("h4", {}, div, title);
  if (err) return sc.text("div", { class: "err" }, div, (err.field ? err.field + ": " : "") + err.message);
  if (!a) return sc.text("div", {}, div, "–");
  const status = a.status || (a.within_limits ? "within limits" : "beyond limits");
  const rows = [["status", status, { class: "status", "data-status": status }]];  // [term, text, its attributes]
  if (a.unallocated_wrench) rows.push(["unallocated", a.unallocated_wrench.map((v) => fmt(v, 1)).join(", ")]);
  if (a.power) {
    rows.push(["output", fmt(a.power.output, 2) + " W"], ["loss", fmt(a.power.loss, 2) + " W"],
      ["total", `${fmt(a.power.total, 2)} W`, { class: "total", "data-power": a.power.total }]);
    if (ref && ref.power && a !== ref) {
      const d = a.power.total - ref.power.total;
      rows.push(["Δ total", `${d >= 0 ? "+" : "−"}${Math.abs(d) >= 0.01 ? Math.abs(d).toFixed(2) : Math.abs(d).toPrecision(2)} W`, { "data-delta": d }]);
    }
  }
  if (a.solve_time_ms !== undefined) rows.push(["solve", fmt(a.solve_time_ms, 2) + " ms"]);
  if (a.iterations !== undefined && a.iterations !== null) rows.push(["iterations", String(a.iterations)]);
  if (a.wrench_residual !== undefined) rows.push(["‖Cᵀτ − F‖∞", a.wrench_residual < 1e-9 ? "< 1e-9" : fmt(a.wrench_residual, 3)]);
  return rowsInto(sc, div, rows);
}

/** A card's rows: [term, text, the value's attributes (optional)]. */
function rowsInto(sc, div, rows) {
  const dl = sc.el("dl", {}, div);
  for (const [term, text, attrs] of rows) {
    sc.text("dt", {}, dl, term);
    sc.text("span", attrs || {}, sc.el("dd", {}, dl), text);
  }
  return div;
}

/** The physics twin's card at the mission's step: its tick's status, tracking error, power, energy, grip. */
function twinCard(sc, parent, at, ref) {
  const div = sc.el("div", { class: "card twin", "data-card": "twin" }, parent);
  sc.text("h4", {}, div, `physics twin (MuJoCo), t = ${at.time.toFixed(2)} s`);
  const grip = Math.max(...at.utilisation);
  const sliding = at.sliding.map((v, i) => (v ? i + 1 : 0)).filter((i) => i);
  const rows = [["status", at.status, { class: "status", "data-status": at.status }],
    ["tracking", `${at.positionError.toFixed(2)} mm`, { "data-tracking": at.positionError }],
    ["total", `${fmt(at.power, 2)} W`, { class: "total", "data-power": at.power }]];
  if (ref && ref.power) {
    const d = at.power - ref.power.total;
    rows.push(["Δ total", `${d >= 0 ? "+" : "−"}${Math.abs(d).toFixed(2)} W`, { "data-delta": d }]);
  }
  rows.push(["energy so far", `${at.energy.toFixed(3)} J`], ["grip used", `${(100 * grip).toFixed(0)} %`],
    ["normal forces", at.normal.map((v) => v.toFixed(0)).join(", ") + " N"],
    ["sliding", sliding.length ? "wheel " + sliding.join(", ") : "none", { "data-sliding": sliding.length }]);
  if (at.demand !== null) rows.push(["command kept", `${(100 * at.demand).toFixed(0)} %`, { "data-demand": at.demand }]);
  return rowsInto(sc, div, rows);
}

/** Draws the page; `answers` false: the inputs and the top view only (an input moved, its answer to come). */
function render(answers = true) {
  if (!S.desc) return;
  showInputs();
  const primary = S.primary.answer;
  const limits = primary ? primary.limits : S.view && S.view.limits;
  if (!limits) return;
  if (!S.view || S.view.desc !== S.desc || S.view.limitsKey !== JSON.stringify(limits.upper)) {
    S.view = { desc: S.desc, limits, limitsKey: JSON.stringify(limits.upper), scales: scales(S.desc, limits) };
  }
  const twin = S.mission ? S.twinStep : null;
  drawTop($("top"), { robot: S.desc, steering: S.steering, wrench: S.wrench, answer: primary, mu: Number($("mu").value) || 0.6, scales: S.view.scales, twin });
  if (!answers) return;
  const cards = sceneOf($("cards"));
  const cmpTitle = $("cmp-criterion").value ? `${$("cmp-criterion").value} / ${$("cmp-backend").value}` : "compare: none";
  card(cards, cards.root, "primary", `${$("criterion").value} / ${$("backend").value}`, primary, S.primary.error, primary);
  card(cards, cards.root, "compare", cmpTitle, S.compare.answer, S.compare.error, primary);
  card(cards, cards.root, "scheme", "Scheme 1 (Eq. 28)", S.scheme, S.schemeError, primary);
  if (twin) twinCard(cards, cards.root, twin, primary);
  cards.end();
  // with a transmission the bars are the motors' torques against the motors' limits (docs/model.md)
  $("bars-title").textContent = S.desc && S.desc.wheels.some((w) => w.transmission) ? "Motor torques" : "Joint torques";
  drawBars($("bars"), jointNames(), primary, S.compare.answer, S.scheme, twin ? twin.torques : null);
}

// --- missions ------------------------------------------------------------------------------------------
function missionState(d, k) {
  return { steering: d.steering[k], joint_velocity: d.joint_velocity[k], acceleration: d.acceleration[k] };
}

/** Whether torques slip somewhere: ||f_i|| > mu N_i (a wheel without load asked for any force slips). */
function slips(robot, tau, N, mu) {
  return robot.wheels.some((w, i) => {
    const f = Math.hypot(tau[2 * i] / w.radius, tau[2 * i + 1] / w.offset);
    return N[i] > 0 ? f > (1 + SLIP_TOL) * mu * N[i] : f > 1e-9;
  });
}

function newTrack(N) {
  return { answers: new Array(N), energy: new Float64Array(N), done: 0, marks: [], counts: { sat: 0, limit: 0, slip: 0 } };
}

function record(M, track, k, answer, power, kind) {
  const d = M.data;
  track.answers[k] = answer;
  const p = power ? power.total : 0;
  track.power = track.power || new Float64Array(d.steps);
  track.power[k] = p;
  track.energy[k] = k === 0 ? 0 : track.energy[k - 1] + 0.5 * (track.power[k - 1] + p) * (d.time[k] - d.time[k - 1]);
  track.done = k + 1;
  const mark = (cls) => { track.marks.push([k, cls]); track.counts[cls]++; };
  if (kind === "scheme") {
    if (!answer.within_limits) mark("limit");
  } else if (answer.status === "saturated") mark("sat");
  else if (answer.joint_saturation && answer.joint_saturation.some((f) => f !== 0)) mark("limit");
  if (slips(S.desc, jointTorques(answer), d.normal_forces[k], d.mu)) mark("slip");
}

$("mission-load").addEventListener("click", loadMission);

async function loadMission() {
  const name = $("mission-select").value;
  $("mission-info").textContent = "loading " + name + "…";
  let data;
  try {
    data = await api.get("/v1/missions/" + encodeURIComponent(name));
  } catch (e) {
    $("mission-info").textContent = "cannot load the mission: " + e.message;
    return;
  }
  stopPlaying();
  S.mission = { data, head: 0, playing: false, ended: false, gen: (S.mission ? S.mission.gen : 0) + 1, tracks: null };
  S.desc = data.robot;
  S.steering = [...data.steering[0]];
  buildSteeringInputs();
  await reconfigure();
  const M = S.mission;
  const N = data.steps;
  M.tracks = { primary: newTrack(N), compare: newTrack(N), scheme: newTrack(N) };
  $("scrub").max = String(N - 1);
  $("scrub").value = "0";
  $("scrub").disabled = false;
  $("mission-play").disabled = false;
  $("mission-exit").disabled = false;
  $("mission-info").dataset.state = "computing";
  showStep();
  computeMission(M);
}

async function computeMission(M) {
  const d = M.data, N = d.steps;
  const robot = robotRef();
  const schemes = (async () => {
    for (let k0 = 0; k0 < N; k0 += SCHEME_CHUNK) {
      const items = [];
      for (let k = k0; k < Math.min(N, k0 + SCHEME_CHUNK); k++) items.push({ state: { steering: d.steering[k], joint_velocity: d.joint_velocity[k] }, wrench: d.wrench[k] });
      const r = await api.post("/v1/schemes", { robot, items });
      if (S.mission !== M) return;
      r.results.forEach((x, j) => record(M, M.tracks.scheme, k0 + j, x.scheme1, x.scheme1.power, "scheme"));
    }
  })();
  const run = async (side, track) => {
    if (!side.ready) return;
    const window_ = [];
    for (let k = 0; k < N; k++) {
      if (S.mission !== M) return;
      const kk = k;
      window_.push(side.stream.step(missionState(d, k), d.wrench[k]).then((a) => { if (S.mission === M) record(M, track, kk, a, a.power, "allocator"); }));
      if (window_.length >= MISSION_WINDOW) await window_.shift();
    }
    await Promise.all(window_);
  };
  try {
    await Promise.all([run(S.primary, M.tracks.primary), run(S.compare, M.tracks.compare), schemes]);
  } catch (e) {
    if (S.mission === M) $("mission-info").textContent = "the mission stopped: " + (e.field ? e.field + ": " : "") + e.message;
    return;
  }
  if (S.mission === M) {
    M.computed = true;
    showStep();
    showTwin();
  }
}

function playable(M) {
  const t = M.tracks;
  return Math.min(t.primary.done, S.compare.ready ? t.compare.done : Infinity, t.scheme.done);
}

$("mission-play").addEventListener("click", () => {
  const M = S.mission;
  if (!M) return;
  if (M.playing) return stopPlaying();
  if (M.head >= M.data.steps - 1) M.head = 0;
  M.playing = true;
  M.ended = false;
  $("mission-play").textContent = "Pause";
  let last = performance.now();
  const frame = (now) => {
    if (S.mission !== M || !M.playing) return;
    const speed = Number($("mission-speed").value);
    M.head = Math.min(M.head + ((now - last) / 1000) * speed / M.data.step, playable(M) - 1, M.data.steps - 1);
    last = now;
    if (M.head >= M.data.steps - 1) {
      M.head = M.data.steps - 1;
      M.ended = true;
      stopPlaying();
    }
    showStep();
    if (M.playing) requestAnimationFrame(frame);
  };
  requestAnimationFrame(frame);
});

function stopPlaying() {
  if (S.mission) S.mission.playing = false;
  $("mission-play").textContent = "Play";
}

$("scrub").addEventListener("input", () => {
  const M = S.mission;
  if (!M) return;
  M.head = Math.min(Number($("scrub").value), Math.max(0, playable(M) - 1));
  M.ended = false;
  showStep();
});

$("mission-exit").addEventListener("click", async () => {
  stopPlaying();
  S.mission = null;
  $("scrub").disabled = true;
  $("mission-play").disabled = true;
  $("mission-exit").disabled = true;
  $("mission-info").dataset.state = "";
  $("mission-info").textContent = "Load a mission to play it step by step through the stream.";
  S.twinStep = null;
  drawTimeline($("timeline"), 1, [[], [], []], 0, 0);
  if (S.inline) useRobot(S.inline);
  else await chooseRobot(S.preset);
});

function showStep() {
  const M = S.mission;
  if (!M || !M.tracks) return;
  const d = M.data;
  const k = Math.max(0, Math.floor(M.head));
  const t = M.tracks;
  S.steering = [...d.steering[k]];
  S.wrench = [...d.wrench[k]];
  S.twist = [...d.twist[k]];
  S.primary.answer = t.primary.answers[k] || null;
  S.compare.answer = t.compare.answers[k] || null;
  S.scheme = t.scheme.answers[k] || null;
  const tw = twinOf(M);
  S.twinStep = tw && tw.index[k] >= 0 ? tickAt(tw.run, tw.index[k]) : null;
  $("scrub").value = String(k);
  render();
  const lanes = [t.primary.marks, t.compare.marks, t.scheme.marks];
  drawTimeline($("timeline"), d.steps, tw ? [...lanes, tw.marks] : lanes, playable(M), k);
  const rows = [["primary", `${$("criterion").value} / ${$("backend").value}`, t.primary]];
  if (S.compare.ready) rows.push(["compare", `${$("cmp-criterion").value} / ${$("cmp-backend").value}`, t.compare]);
  rows.push(["scheme", "Scheme 1 (Eq. 28)", t.scheme]);
  const ref = t.primary.done > k ? t.primary.energy[k] : null;
  const info = $("mission-info");
  const state = M.ended ? "ended" : M.playing ? "playing" : M.computed ? "ready" : "computing";
  info.dataset.state = state;
  info.dataset.step = String(k);
  info.innerHTML = `<div>${d.title}: step ${k + 1} of ${d.steps}, t = ${d.time[k].toFixed(2)} s (${state}; computed ${playable(M)} of ${d.steps});
    ${S.twin ? "" : "a simulated run of the physics twin: load its simulate_run.json (below the buttons)"}</div>
    <table><tr><th>allocator</th><th>energy so far (J)</th><th>vs primary (J)</th><th>saturated</th><th>at a limit</th><th>slips</th></tr>
    ${rows.map(([cls, name, tr]) => {
      const e = tr.done > k ? tr.energy[k] : null;
      const upto = tr.marks.filter(([j]) => j <= k);
      const count = (c) => upto.filter(([, x]) => x === c).length;
      return `<tr data-track="${cls}" data-energy="${e === null ? "" : e}"><th>${name}</th><td>${e === null ? "…" : e.toFixed(3)}</td>
        <td>${e === null || ref === null || cls === "primary" ? "" : (e - ref >= 0 ? "+" : "") + (e - ref).toFixed(3)}</td>
        <td>${count("sat")}</td><td>${count("limit")}</td><td>${count("slip")}</td></tr>`;
    }).join("")}${tw ? twinRow(tw, S.twinStep, ref) : ""}</table>`;
}

/** The loaded twin run when it is a run of mission M step by step: its tick per step and its marks (cached). */
function twinOf(M) {
  const tw = S.twin;
  if (!tw || !tw.run || tw.run.mission !== M.data.name) return null;
  if (!M.twin || M.twin.source !== tw) {
    const index = tickIndex(tw.run, M.data);
    M.twin = { source: tw, run: tw.run, index, marks: twinMarks(tw.run, index) };
  }
  return M.twin;
}

function twinRow(tw, at, ref) {
  const name = `physics twin: ${tw.run.backend} / ${tw.run.criterion} on ${tw.run.summary.robot || "its robot"} (MuJoCo, closed loop; ticks)`;
  if (!at) return `<tr data-track="twin-steps" data-energy=""><th>${name}</th><td colspan="5">(the run ended before this step)</td></tr>`;
  const c = twinCounts(tw.run, at.tick);
  const d = ref === null ? "" : (at.energy - ref >= 0 ? "+" : "") + (at.energy - ref).toFixed(3);
  return `<tr data-track="twin-steps" data-energy="${at.energy}" data-tick="${at.tick}"><th>${name}</th><td>${at.energy.toFixed(3)}</td>
    <td>${d}</td><td>${c.sat}</td><td>${c.limit}</td><td>${c.slip}</td></tr>`;
}

// --- a simulated run of the physics twin, beside the model's ------------------------------------------
// `pcw-allocator simulate --mission M --backend B --criterion C --out DIR` (docs/twin.md) writes DIR/simulate.json:
// the closed loop in MuJoCo, its energy measured from the simulator's torques and joint velocities. The page
// reads that file here, in the browser (the service does not run the twin: it sits above the service's layer).
$("twin-file").addEventListener("change", async () => {
  const file = $("twin-file").files[0];
  const box = $("twin-info");
  box.dataset.state = "";
  if (!file) { box.textContent = ""; return; }
  let twin;
  try {
    twin = { file: file.name, ...readTwinFile(await file.text()) };
  } catch (e) {
    box.dataset.state = "error";
    box.textContent = `${file.name}: ${e.message}`;
    return;
  }
  S.twin = twin;
  showTwin();
  if (S.mission && S.mission.tracks) showStep();
});

function showTwin() {
  const box = $("twin-info");
  if (!S.twin) return;
  const run = S.twin.summary, steps = S.twin.run;
  const M = S.mission;
  const same = M && run.mission === M.data.name;
  let model = null, upto = null;  // the page's energy over the run's duration (a run may be cut short)
  if (same && M.tracks && M.tracks.primary.done === M.data.steps) {
    const T = typeof run.duration_s === "number" ? run.duration_s : Infinity;
    let k = 0;
    while (k + 1 < M.data.steps && M.data.time[k + 1] <= T + 1e-9) k++;
    model = M.tracks.primary.energy[k];
    upto = M.data.time[k];
  }
  const num = (v, d = 3) => (typeof v === "number" ? v.toFixed(d) : "–");
  box.dataset.state = "loaded";
  box.dataset.measured = String(run.energy.measured_j);
  box.innerHTML = `<table><tr><th>physics twin (MuJoCo, closed loop)</th><th>energy (J)</th><th>model's (J)</th>
    <th>saturated ticks</th><th>sliding ticks</th><th>tracking RMS (mm)</th></tr>
    <tr data-track="twin"><th>${run.mission || "?"}: ${run.backend || "?"} / ${run.criterion || "?"}, ${run.ticks || "?"} ticks</th>
    <td>${num(run.energy.measured_j)}</td>
    <td data-model="${model === null ? "" : model}">${model !== null ? `${num(model)} (this page, open loop, to t = ${upto.toFixed(2)} s)` : num(run.energy.predicted_j) + " (the twin's prediction)"}</td>
    <td>${run.saturation ? run.saturation.ticks_saturated : "–"}</td><td>${run.slip ? run.slip.ticks_a_loaded_wheel_slides : "–"}</td>
    <td>${run.tracking ? num(run.tracking.position_rms_mm, 2) : "–"}</td></tr></table>
    ${M && !same ? `<div>(a run of mission ${run.mission}, not of the one loaded here)</div>` : ""}
    <div data-steps="${steps ? "yes" : "no"}">${steps
    ? `Step by step: the twin's tick at each of the mission's steps (${steps.ticks.time.length} ticks every ${(1e3 * steps.control_period).toFixed(0)} ms)
       in the table above, on the time line's lowest row, in the top view (teal arrows: its contact forces) and the bars (teal ticks: its torques).
       Its energy so far is the ticks' (torques held over each period); the total above is measured at every physics step.`
    : `This file is the run's summary; its step by step is in simulate_run.json beside it.`}</div>`;
}

// contact forces are exported for the tests' use of the page's own drawing functions
window.pcwDraw = { contactForces };
start();
