// A physics twin's run, read in the browser (sent nowhere), beside the model's run of the same mission.
// `pcw-allocator simulate --mission M --out DIR` (docs/twin.md) writes DIR/simulate.json (the run's summary)
// and DIR/simulate_run.json (that summary and every control tick: studies/twin_run.py). The first gives the
// summary table; the second also plays step by step: at each of the mission's steps the twin's tick at that
// time (the last one at or before it), on the time line, in the top view, the bars and its card.

export const RUN_FORMAT = "pcw-allocator twin run";
const TICK_ARRAYS = ["time", "pose", "torques", "steering", "status", "joint_saturation", "energy", "power",
  "normal_force", "utilisation", "sliding", "position_error_mm"];

/** {summary, run} of a file's text: a simulate_run.json (run: its ticks) or a simulate.json (run: null).
 * Throws an Error naming what is missing. */
export function readTwinFile(text) {
  const raw = JSON.parse(text);
  if (raw && typeof raw.format === "string" && raw.format.startsWith(RUN_FORMAT)) {
    const t = raw.ticks || {};
    const missing = TICK_ARRAYS.find((k) => !Array.isArray(t[k]) || t[k].length !== (t.time || []).length);
    if (missing || !t.time.length) throw new Error(`no ticks.${missing || "time"}: not a whole simulate_run.json`);
    if (!raw.summary || !raw.summary.energy) throw new Error("no summary: not a whole simulate_run.json");
    return { summary: raw.summary, run: raw };
  }
  if (!raw || !raw.energy || typeof raw.energy.measured_j !== "number") {
    throw new Error("no energy.measured_j: not a simulate.json");
  }
  return { summary: raw, run: null };
}

/** Per step of the mission `data`: the index of the twin's tick at its time (the last at or before it),
 * or -1 after the run's end (a run cut short with --duration). */
export function tickIndex(run, data) {
  const t = run.ticks.time, end = t[t.length - 1] + run.control_period;
  const out = new Int32Array(data.steps);
  let j = 0;
  for (let k = 0; k < data.steps; k++) {
    const tk = data.time[k];
    while (j + 1 < t.length && t[j + 1] <= tk + 1e-9) j++;
    out[k] = tk < end - 1e-9 ? j : -1;
  }
  return out;
}

/** The twin at tick j, as the page draws it. */
export function tickAt(run, j) {
  const t = run.ticks;
  return {
    tick: j, time: t.time[j], torques: t.torques[j], steering: t.steering[j], status: t.status[j],
    jointSaturation: t.joint_saturation[j], power: t.power[j], energy: t.energy[j], normal: t.normal_force[j],
    utilisation: t.utilisation[j], sliding: t.sliding[j], positionError: t.position_error_mm[j],
    demand: t.demand_scale ? t.demand_scale[j] : null,
  };
}

/** The time line's marks of the twin's run at the mission's steps: [k, "sat" | "limit" | "slip"] where a
 * tick between step k - 1 and step k saturated, had a joint at a limit or had a loaded wheel sliding. */
export function twinMarks(run, index) {
  const t = run.ticks, marks = [];
  let j0 = 0;
  for (let k = 0; k < index.length; k++) {
    const j1 = index[k];
    if (j1 < 0) break;
    const kinds = new Set();
    for (let j = j0; j <= j1; j++) {
      if (t.status[j] === "saturated") kinds.add("sat");
      else if (t.joint_saturation[j].some((f) => f !== 0)) kinds.add("limit");
      if (t.sliding[j].some((s) => s)) kinds.add("slip");
    }
    for (const kind of kinds) marks.push([k, kind]);
    j0 = j1 + 1;
  }
  return marks;
}

/** Counts of the twin's ticks up to tick j: saturated, a joint at a limit (not saturated), a loaded wheel sliding. */
export function twinCounts(run, j) {
  const t = run.ticks, c = { sat: 0, limit: 0, slip: 0 };
  for (let i = 0; i <= j; i++) {
    if (t.status[i] === "saturated") c.sat++;
    else if (t.joint_saturation[i].some((f) => f !== 0)) c.limit++;
    if (t.sliding[i].some((s) => s)) c.slip++;
  }
  return c;
}
