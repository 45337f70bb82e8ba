// Drawing: the top view (platform, casters, contact forces, grip limits, the wrench arrow and m_z dial), the
// torque bars against their limits, the mission's time line. SVG by hand, no library; each redraw updates
// the elements drawn the last time (retained.js) instead of building them again.
// Conventions (docs/spec.md section 1): x forward, y left; e_i = (cos phi, sin phi); the wheel trails its axis, its
// contact at p_i - b_i e_i; the contact force is f_i = (tau_roll / r) e_i + (tau_steer / b) n_i with
// n_i = (-sin phi, cos phi) (the force rows of C_i^T).

import { sceneOf } from "./retained.js";

export const SIZE = 560;

/** The joints' torques of an answer: `joint_torques` (G^T tau_m) with a transmission, else its torques. */
export function jointTorques(answer) {
  return answer.joint_torques || answer.torques;
}

/** A wheel's transmission G (q_dot_m = G q_dot) from its description: the kinds of allocator/transmission.py
 * (TRANSMISSION_KINDS, docs/model.md "Transmissions"), or the identity without one. */
export function gearOf(t) {
  if (!t) return [[1, 0], [0, 1]];
  if (t.matrix) return t.matrix;
  const nr = t.rolling_ratio ?? 1, ns = t.steering_ratio ?? 1;
  if (t.kind === "geared") return [[nr, 0], [0, ns]];
  if (t.kind === "coupled") return [[nr, nr * t.coupling], [0, ns]];
  if (t.kind === "differential") {
    const [a1, a2] = t.actuator_reduction ?? [1, 1], [j1, j2] = t.joint_reduction ?? [1, 1];
    return [[a1 * j1, a1 * j2], [a2 * j1, -a2 * j2]];
  }
  return [[1, 0], [0, 1]];
}

/** The largest joint torques the motors' limits reach, |G^T| u per wheel (the joints' limits without a
 * transmission): what the top view's force scale is sized by. */
export function jointReach(robot, limits) {
  const upper = [];
  robot.wheels.forEach((w, i) => {
    const G = gearOf(w.transmission), u = [limits.upper[2 * i], limits.upper[2 * i + 1]];
    for (let j = 0; j < 2; j++) upper.push(Math.abs(G[0][j]) * u[0] + Math.abs(G[1][j]) * u[1]);
  });
  return { lower: upper.map((v) => -v), upper };
}

/** Contact forces (n x 2, platform frame, N) of the torques at the steering angles. */
export function contactForces(robot, steering, tau) {
  return robot.wheels.map((w, i) => {
    const c = Math.cos(steering[i]), s = Math.sin(steering[i]);
    const along = tau[2 * i] / w.radius, across = tau[2 * i + 1] / w.offset;
    return [along * c - across * s, along * s + across * c];
  });
}

/** Per wheel: how much of its grip the torques use: the circle's ||f|| / (mu N) (from the answer), or the
 * Eq. 33 box's largest |tau_j| / limit_j of its two joints. */
export function utilisation(answer) {
  if (answer.contact_utilisation) return answer.contact_utilisation;
  const { lower, upper } = answer.limits;
  const out = [];
  for (let j = 0; j < answer.torques.length; j += 2) {
    const u = (k) => { const t = answer.torques[k], lim = t >= 0 ? upper[k] : -lower[k]; return lim > 0 ? Math.abs(t) / lim : (t === 0 ? 0 : Infinity); };
    out.push(Math.max(u(j), u(j + 1)));
  }
  return out;
}

/** The scales of the top view: metres to pixels, and newtons to metres for the forces (so that the largest
 * grip limit spans a third of the smallest wheel spacing) and for the wrench (the robot's force capacity
 * to the platform's half-size). */
export function scales(robot, motorLimits) {
  const ws = robot.wheels;
  const limits = ws.some((w) => w.transmission) ? jointReach(robot, motorLimits) : motorLimits;
  const reach = Math.max(...ws.map((w) => Math.hypot(w.x, w.y) + w.offset + w.radius)) + 0.12;
  const px = (SIZE / 2 - 20) / reach;
  let spacing = Infinity;
  for (let i = 0; i < ws.length; i++) for (let j = i + 1; j < ws.length; j++) spacing = Math.min(spacing, Math.hypot(ws[i].x - ws[j].x, ws[i].y - ws[j].y));
  if (!isFinite(spacing)) spacing = 0.3;
  const grip = Math.max(...ws.map((w, i) => Math.max(limits.upper[2 * i] / w.radius, limits.upper[2 * i + 1] / w.offset)));
  const capacity = ws.reduce((a, w, i) => a + limits.upper[2 * i] / w.radius, 0);
  const moment = ws.reduce((a, w, i) => a + Math.hypot(w.x, w.y) * limits.upper[2 * i] / w.radius, 0);
  return { px, force: (0.33 * spacing) / grip, wrench: (0.85 * reach) / capacity, capacity, moment, reach };
}

const toPx = (sc, x, y) => [SIZE / 2 + x * sc.px, SIZE / 2 - y * sc.px];

const r1 = (v) => Math.round(v * 10) / 10;  // pixels to a tenth: attributes that did not move stay the same

function arrow(sc, g, x0, y0, x1, y1, cls) {
  const dx = x1 - x0, dy = y1 - y0, len = Math.hypot(dx, dy);
  if (len < 1) return;
  const ux = dx / len, uy = dy / len, h = Math.min(10, len * 0.5);
  sc.el("line", { x1: r1(x0), y1: r1(y0), x2: r1(x1 - ux * h * 0.8), y2: r1(y1 - uy * h * 0.8), class: cls }, g);
  sc.el("polygon", { points: `${r1(x1)},${r1(y1)} ${r1(x1 - ux * h - uy * h * 0.5)},${r1(y1 - uy * h + ux * h * 0.5)} ${r1(x1 - ux * h + uy * h * 0.5)},${r1(y1 - uy * h - ux * h * 0.5)}`, class: cls + "-head" }, g);
}

/**
 * The top view. `view` = {robot, steering, wrench, answer, mu, scales}; `answer` may be null (no answer
 * yet). Handles carry data-drag = "wrench" | "dial" | "wheel" (with data-wheel) for the pointer code.
 */
export function drawTop(svg, view) {
  const { robot, steering, wrench, answer } = view;
  const sc = view.scales;
  const S = sceneOf(svg);
  const el = (name, attrs, parent = svg) => S.el(name, attrs, parent);
  const label = (attrs, text) => S.text("text", attrs, svg, text);
  const ws = robot.wheels;
  const xs = ws.map((w) => w.x), ys = ws.map((w) => w.y);
  const m = 0.06;
  const [x0, y0] = toPx(sc, Math.min(...xs) - m, Math.max(...ys) + m);
  const [x1, y1] = toPx(sc, Math.max(...xs) + m, Math.min(...ys) - m);
  el("rect", { x: x0, y: y0, width: x1 - x0, height: y1 - y0, rx: 8, class: "platform" }, svg);
  const [cx, cy] = toPx(sc, 0, 0);
  // m_z dial: a ring; the arc from the top (0) to the handle is m_z (a full half-turn = the moment scale)
  const R = Math.min(x1 - x0, y1 - y0) * 0.32;
  el("circle", { cx, cy, r: R, class: "dial" }, svg);
  const frac = Math.max(-0.999, Math.min(0.999, wrench[2] / sc.moment));
  const a = frac * Math.PI;  // counter-clockwise positive, from +y (up on the screen)
  const hx = cx - R * Math.sin(a), hy = cy - R * Math.cos(a);
  el("path", { d: Math.abs(frac) > 1e-3 ? `M ${r1(cx)} ${r1(cy - R)} A ${r1(R)} ${r1(R)} 0 ${Math.abs(a) > Math.PI ? 1 : 0} ${a > 0 ? 0 : 1} ${r1(hx)} ${r1(hy)}` : "", class: "dial-arc" }, svg);
  el("circle", { cx: hx, cy: hy, r: 8, class: "dial-handle", "data-drag": "dial" }, svg);
  label({ x: r1(cx + 6), y: r1(cy - R - 6) }, `m_z ${wrench[2].toFixed(2)} N·m`);
  // casters
  const util = answer ? utilisation(answer) : null;
  const forces = answer ? contactForces(robot, steering, jointTorques(answer)) : null;
  ws.forEach((w, i) => {
    const c = Math.cos(steering[i]), s = Math.sin(steering[i]);
    const [px, py] = toPx(sc, w.x, w.y);
    const [qx, qy] = toPx(sc, w.x - w.offset * c, w.y - w.offset * s);
    const deg = (-steering[i] * 180) / Math.PI;
    if (answer) {  // the grip limit around the contact point: mu N circle, or the Eq. 33 box in the caster frame
      const g = el("g", { transform: `translate(${qx} ${qy}) rotate(${deg})` }, svg);
      const hot = util[i] >= 1 - 1e-6 ? " hot" : "";
      if (answer.normal_forces) {
        el("circle", { cx: 0, cy: 0, r: view.mu * answer.normal_forces[i] * sc.force * sc.px, class: "grip" + hot }, g);
      } else if (!answer.joint_torques) {  // with a transmission the motors' box is not a box of contact forces
        const { lower, upper } = answer.limits;
        const ax0 = (lower[2 * i] / w.radius) * sc.force * sc.px, ax1 = (upper[2 * i] / w.radius) * sc.force * sc.px;
        const ay0 = (lower[2 * i + 1] / w.offset) * sc.force * sc.px, ay1 = (upper[2 * i + 1] / w.offset) * sc.force * sc.px;
        el("rect", { x: ax0, y: -ay1, width: ax1 - ax0, height: ay1 - ay0, class: "grip" + hot }, g);
      }
    }
    el("line", { x1: px, y1: py, x2: qx, y2: qy, class: "arm" }, svg);
    const wheel = el("g", { transform: `translate(${qx} ${qy}) rotate(${deg})` }, svg);
    el("rect", { x: -w.radius * sc.px, y: -Math.max(4, 0.35 * w.radius * sc.px), width: 2 * w.radius * sc.px, height: 2 * Math.max(4, 0.35 * w.radius * sc.px), rx: 2, class: "wheel", "data-drag": "wheel", "data-wheel": i }, wheel);
    el("circle", { cx: px, cy: py, r: 3.5, class: "axis" }, svg);
    if (answer) {
      const [fx, fy] = forces[i];
      arrow(S, svg, qx, qy, qx + fx * sc.force * sc.px, qy - fy * sc.force * sc.px, "force");
      label({ x: r1(px + (w.x >= 0 ? 8 : -70)), y: r1(py + (w.y >= 0 ? -10 : 20)), class: "util", "data-util": i },
        isFinite(util[i]) ? `${(100 * util[i]).toFixed(0)} % grip` : "∞ (lifted)");
    }
  });
  // the wrench arrow (f_x, f_y) from the reference point, its tip a handle
  const [tx, ty] = toPx(sc, wrench[0] * sc.wrench, wrench[1] * sc.wrench);
  arrow(S, svg, cx, cy, tx, ty, "wrench");
  el("circle", { cx: tx, cy: ty, r: 10, class: "handle", "data-drag": "wrench" }, svg);
  label({ x: r1(tx + 12), y: r1(ty - 6) }, `(${wrench[0].toFixed(1)}, ${wrench[1].toFixed(1)}) N`);
  label({ x: 8, y: SIZE - 24, class: "scale" }, `contact forces: ${(50 / (sc.force * sc.px)).toFixed(0)} N per 50 px`);
  label({ x: 8, y: SIZE - 8, class: "scale" }, `wrench: ${(50 / (sc.wrench * sc.px)).toFixed(0)} N per 50 px; dial half-turn = ${sc.moment.toFixed(0)} N·m`);
  S.end();
}

/** The pointer position in the top view's metres. */
export function fromPx(svg, sc, ev) {
  const r = svg.getBoundingClientRect();
  const X = ((ev.clientX - r.left) / r.width) * SIZE, Y = ((ev.clientY - r.top) / r.height) * SIZE;
  return [(X - SIZE / 2) / sc.px, (SIZE / 2 - Y) / sc.px];
}

/** The m_z of a pointer on the dial (the inverse of drawTop's mapping). */
export function dialMoment(sc, x, y) {
  return (Math.atan2(-x, y) / Math.PI) * sc.moment;
}

/**
 * The torque bars: one row per joint, the track spanning [lower, upper] (the widest limit of the joints
 * sets the scale), the primary answer's bar, ticks for the compared answer and Scheme 1.
 */
export function drawBars(box, names, primary, compare, scheme, twin = null) {
  const S = sceneOf(box);
  if (!primary) return S.end();
  const { lower, upper } = primary.limits;
  const span = Math.max(...upper.map(Math.abs), ...lower.map(Math.abs), ...(scheme ? scheme.torques.map(Math.abs) : [0]));
  const W = 300, X = (t) => r1(W / 2 + (t / span) * (W / 2 - 4));
  const tick = (svg, t, cls) => S.el("line", { x1: X(t), y1: 2, x2: X(t), y2: 20, class: cls }, svg);
  primary.torques.forEach((t, j) => {
    S.text("div", { class: "name", title: names[j] }, box, names[j]);
    const svg = S.el("svg", { viewBox: `0 0 ${W} 22`, preserveAspectRatio: "none" }, box);
    S.el("rect", { x: X(lower[j]), y: 3, width: r1(X(upper[j]) - X(lower[j])), height: 16, class: "track" }, svg);
    const flag = primary.joint_saturation ? primary.joint_saturation[j] : 0;
    S.el("rect", { x: Math.min(X(0), X(t)), y: 6, width: r1(Math.abs(X(t) - X(0))), height: 10, class: "bar" + (flag ? " at-limit" : "") }, svg);
    S.el("line", { x1: X(0), y1: 1, x2: X(0), y2: 21, class: "zero" }, svg);
    if (compare && compare.torques) tick(svg, compare.torques[j], "tick-compare");
    if (scheme) tick(svg, scheme.torques[j], "tick-scheme");
    if (twin) tick(svg, twin[j], "tick-twin");
    const val = S.el("div", { class: "val", "data-joint": j, "data-torque": String(t), "data-saturation": String(flag) }, box);
    S.text("span", {}, val, t.toFixed(3) + " ");
    if (flag) S.text("span", { class: "flag", title: flag > 0 ? "at its upper limit" : "at its lower limit" }, val, flag > 0 ? "▲" : "▼");
  });
  S.end();
}

/** The mission's time line: the computed part shaded, per lane (primary, compared, Scheme 1, and the twin's
 * run when one is loaded) a mark at each step where something saturates, sits at a limit or slips, and the
 * play head. */
export function drawTimeline(svg, steps, lanes, done, head) {
  const S = sceneOf(svg);
  const W = 1000, H = 70, lh = H / lanes.length, X = (k) => r1(steps > 1 ? (k / (steps - 1)) * W : 0);
  S.el("rect", { x: 0, y: 0, width: done > 0 ? X(done - 1) : 0, height: H, class: "done" }, svg);
  for (let l = 1; l < lanes.length; l++) S.el("line", { x1: 0, y1: r1(l * lh), x2: W, y2: r1(l * lh), class: "lane" }, svg);
  lanes.forEach((marks, l) => {
    for (const [k, kind] of marks) S.el("line", { x1: X(k), y1: r1(l * lh + 2), x2: X(k), y2: r1((l + 1) * lh - 2), class: kind }, svg);
  });
  S.el("line", { x1: X(head), y1: 0, x2: X(head), y2: H, class: "head" }, svg);
  S.end();
}
