"""Sensitivity study of the reproduction (issue 6): the parameters the paper does not give, swept over
physically plausible ranges, and a one-row calibration.

For every sweep point the scenario is run with Scheme 1, Scheme 2, the paper's GPM (``paper`` criterion,
warm-started) and the exact energy optimum; the study reports how the saving in total energy against
Scheme 2 and the reductions of the positive and negative peak torque move (all energies exact).

Calibration (a fair test, not a fit): each unknown *alone* is set so that Scheme 1's total energy equals
the paper's Table 2 row for Scheme 1 (1.38e4 J); the other rows (Scheme 1's loss, Scheme 2, the optimised
distribution), the saving and the peaks are then *predicted* at that value and set beside the paper's.
Nothing is tuned to more than that one number.

Run: ``pcw-allocator reproduce --sensitivity-only --out out`` (``--quick`` for a shortened smoke run). The
sweeps' record in docs/ comes from the same points run as a sweep (docs/sweeps/sensitivity.toml, then
``pcw-allocator sweep-report``: studies.sweep_report.write_sensitivity, in this module's format); this
module's own sweep() stays as the in-process reference the tests compare the sweep with.
"""

from __future__ import annotations

import json
import math
import os

import numpy as np

from .reproduce import PAPER, robot_description, run_scenario, scheme_summary

# name -> (values, unit, why the range is plausible). The preset's value is inside each range.
SWEEPS = {
    "speed": ([1.0, 2.0, 4.0, 8.0, 12.0, 16.0], "-",
              "k = 1 is the paper's; the required torques grow ~k^2, so k ~ 13 brings Scheme 1's peak torque "
              "to the traction limit the paper's Fig. 10 shows"),
    "delta": ([0.001, 0.003, 0.01, 0.03, 0.1], "N m",
              "the spec's default 0.01; the paper's 0.1 at the top; affects only the GPM criteria (energies exact)"),
    "rolling_inertia": ([0.0005, 0.002, 0.005, 0.01], "kg m^2",
                        "a 0.05 m wheel of 0.4-4 kg (disc 1/2 m r^2) plus a hub-motor rotor"),
    "steering_inertia": ([0.002, 0.005, 0.01, 0.02, 0.05], "kg m^2",
                         "the 5 kg caster module about its steering axis, radius of gyration 0.02-0.1 m"),
    "platform_inertia": ([1.0, 2.17, 4.0, 6.5], "kg m^2",
                         "52 kg: a compact mass (1.0), a uniform 0.5 m plate (2.17), up to all of it at the "
                         "corners, m (L/2)^2 * 2 = 6.5"),
    "rolling_coulomb": ([0.0, 0.02, 0.05, 0.1, 0.2, 0.5], "N m",
                        "bearing and motor drag plus tyre rolling resistance c_rr N r, with c_rr 0.005-0.05 "
                        "and N r = 177 N * 0.05 m = 8.8 N m"),
    "rolling_viscous": ([0.0, 0.005, 0.02, 0.05], "N m s/rad",
                        "motor/gear damping; 0.05 doubles Coulomb 0.2 at the peak rolling rate ~8 rad/s"),
    "steering_coulomb": ([0.0, 0.02, 0.05, 0.1, 0.2, 0.5], "N m",
                         "steering bearing drag plus tyre scrub; scrub torque of a 0.05 m tyre under 177 N "
                         "can reach ~0.5 N m"),
}
ROBOT_KEYS = ("rolling_inertia", "steering_inertia", "platform_inertia", "rolling_coulomb", "rolling_viscous",
              "steering_coulomb", "steering_viscous")
# search brackets for the calibration (wide on purpose: it answers "what would it take")
CALIBRATION = {
    "speed": (1.0, 60.0),
    "rolling_coulomb": (0.0, 50.0),
    "rolling_viscous": (0.0, 20.0),
    "steering_coulomb": (0.0, 50.0),
    "rolling_inertia": (0.0, 1e4),
    "steering_inertia": (0.0, 1e4),
    "platform_inertia": (0.0, 1e6),
}
STUDY_SCHEMES = ("scheme1", "scheme2", "paper_gpm", "energy_optimum")
# GPM stopping tolerance in the sweeps: 1e-6 changes the GPM's exact energy by < 1e-4 relative against the
# library default 1e-8 (measured on the first 20 s at k = 1) at a third of the iterations
SWEEP_TOLERANCE = 1e-6


def _robot(base, overrides, key=None, value=None):
    from allocator.robot import load_robot

    o = {k: v for k, v in (overrides or {}).items() if v is not None and k in ROBOT_KEYS}
    if key in ROBOT_KEYS:
        o[key] = value
    return load_robot(robot_description(base, **o))


def point_metrics(run) -> dict:
    """The study's numbers for one run of the scenario."""
    s = {k: scheme_summary(run, k) for k in run.torques}
    out = {"scheme1_total_J": s["scheme1"]["energy_total_J"], "scheme1_loss_J": s["scheme1"]["energy_loss_J"],
           "scheme2_total_J": s["scheme2"]["energy_total_J"], "duration_s": float(run.time[-1])}
    for opt in ("paper_gpm", "energy_optimum"):
        if opt not in s:
            continue
        o, r2 = s[opt], s["scheme2"]
        ref_pos = max(s["scheme1"]["peak_positive_torque"], r2["peak_positive_torque"])
        ref_neg = max(abs(s["scheme1"]["peak_negative_torque"]), abs(r2["peak_negative_torque"]))
        out[opt] = {
            "total_J": o["energy_total_J"],
            "saving_vs_scheme2_percent": 100.0 * (1 - o["energy_total_J"] / r2["energy_total_J"]),
            "peak_positive_reduction_percent": 100.0 * (1 - o["peak_positive_torque"] / ref_pos),
            "peak_negative_reduction_percent": 100.0 * (1 - abs(o["peak_negative_torque"]) / ref_neg),
            "steps_over_limit": o["steps_over_limit"],
        }
    out["saturated_steps"] = {k: run.status.get(k, {}).get("saturated", 0) for k in ("paper_gpm", "energy_optimum")}
    out["scheme_steps_over_limit"] = max(s["scheme1"]["steps_over_limit"], s["scheme2"]["steps_over_limit"])
    out["scheme1_peak_abs_torque"] = max(s["scheme1"]["peak_positive_torque"], -s["scheme1"]["peak_negative_torque"])
    return out


def sweep(base="paper-4pcw", overrides=None, sweeps=None, duration=None, delta=0.01, exact_backend="clarabel",
          progress=True, checkpoint=None) -> dict:
    """Run every sweep point; returns {param: [{"value": v, **metrics}, ...]}.

    Points with the same configuration (each sweep passes through the preset's values) are run once.
    checkpoint: a JSON path rewritten after every point (partial results of a long study)."""
    from tqdm import tqdm

    from allocator.trajectory import PaperTrajectory, TrajectoryStates, trajectory_states

    names = list(sweeps or SWEEPS)
    unknown = set(names) - set(SWEEPS)
    if unknown:
        raise ValueError(f"--sweep: unknown parameter(s) {sorted(unknown)}; known: {sorted(SWEEPS)}")
    points = [(p, v) for p in names for v in SWEEPS[p][0]]
    base_speed = float((overrides or {}).get("speed") or 1.0)
    states_cache = {}
    out = {p: [] for p in names}
    bar = tqdm(points, desc="sensitivity", unit="point", disable=not progress)
    done = {}
    for p, v in bar:
        bar.set_postfix_str(f"{p}={v:g}")
        robot = _robot(base, overrides, p, v)
        speed = v if p == "speed" else base_speed
        d = delta if p != "delta" else v
        dur = None if duration is None else min(duration, PaperTrajectory(speed).duration)
        config = (speed, d, dur, json.dumps(robot.to_description(), sort_keys=True))
        if config in done:
            out[p].append({"value": v, **done[config]})
            continue
        # the kinematic states depend on geometry and speed only, not on inertias or friction
        key = (speed, dur)
        if key not in states_cache:
            states_cache[key] = trajectory_states(robot, PaperTrajectory(speed), duration=dur)
        st = states_cache[key]
        if True:  # the cached states' wrench may belong to another robot: recompute it for this one
            wrench = np.array([robot.required_wrench(ph, tw, a) for ph, tw, a in
                               zip(st.steering, st.twist, st.acceleration)])
            st = TrajectoryStates(st.time, st.pose, st.twist, st.acceleration, st.steering, st.steering_rate,
                                  st.joint_velocity, wrench)
        run = run_scenario(robot, speed, dur, delta=d, exact_backend=exact_backend, schemes=STUDY_SCHEMES,
                           tolerance=SWEEP_TOLERANCE,
                           iterations=False, progress=False, states=st)
        done[config] = point_metrics(run)
        out[p].append({"value": v, **done[config]})
        if checkpoint:
            with open(checkpoint, "w") as fh:
                json.dump(out, fh, indent=1)
    bar.close()
    return out


# --- calibration --------------------------------------------------------------------------------------
def scheme1_energy(base, overrides, key, value, duration=None, _cache={}):  # noqa: B006 (a deliberate memo)
    """Scheme 1's exact energy (total, loss) along the trajectory with one unknown set to value."""
    from allocator.energy import trajectory_energy
    from allocator.schemes import scheme1
    from allocator.trajectory import PaperTrajectory, trajectory_states

    robot = _robot(base, overrides, key, value)
    speed = value if key == "speed" else float((overrides or {}).get("speed") or 1.0)
    dur = None if duration is None else min(duration, PaperTrajectory(speed).duration)
    ck = (base, speed, dur)
    if ck not in _cache:
        _cache[ck] = trajectory_states(robot, PaperTrajectory(speed), duration=dur)
    st = _cache[ck]
    tau = []
    for ph, tw, a, qd in zip(st.steering, st.twist, st.acceleration, st.joint_velocity):
        C = robot.constraint_matrix(ph)
        F = robot.required_wrench(ph, tw, a)
        if robot.has_friction:
            F = F + C.T @ robot.joint_friction(qd)
        tau.append(scheme1(C, F))
    e = trajectory_energy(st.time, np.array(tau), st.joint_velocity, robot.kappa_a, robot.kappa_b, 0.0)
    return e.total, e.loss


def calibrate(key, target, base="paper-4pcw", overrides=None, duration=None, rtol=1e-4) -> dict:
    """The value of `key` alone at which Scheme 1's total energy equals target (J), by bisection on the
    bracket of CALIBRATION (Scheme 1's energy grows monotonically with each of these parameters)."""
    lo, hi = CALIBRATION[key]

    def f(v):
        return scheme1_energy(base, overrides, key, v, duration)[0]

    e_lo, e_hi = f(lo), f(hi)
    if not (e_lo <= target <= e_hi):
        return {"parameter": key, "reached": False, "bracket": [lo, hi], "energy_at_bracket_J": [e_lo, e_hi]}
    for _ in range(200):
        mid = 0.5 * (lo + hi) if key != "speed" else math.sqrt(lo * hi)
        e = f(mid)
        if e < target:
            lo = mid
        else:
            hi = mid
        if hi - lo <= rtol * max(hi, 1e-12):
            break
    v = 0.5 * (lo + hi)
    total, loss = scheme1_energy(base, overrides, key, v, duration)
    return {"parameter": key, "reached": True, "value": v, "scheme1_total_J": total, "scheme1_loss_J": loss}


def predict(cal: dict, base="paper-4pcw", overrides=None, duration=None, delta=0.01, exact_backend="clarabel",
            progress=True) -> dict:
    """Run the whole scenario at a calibrated value and set the predicted rows beside the paper's."""
    key, v = cal["parameter"], cal["value"]
    robot = _robot(base, overrides, key, v)
    speed = v if key == "speed" else float((overrides or {}).get("speed") or 1.0)
    run = run_scenario(robot, speed, duration, delta=delta, exact_backend=exact_backend, tolerance=SWEEP_TOLERANCE,
                       schemes=("scheme1", "scheme2", "paper_gpm", "energy_zone", "energy_optimum"),
                       iterations=False, progress=progress, desc=f"predict {key}={v:.4g}")
    s = {k: scheme_summary(run, k) for k in run.torques}
    rows = {k: {f: s[k][f] for f in ("energy_loss_J", "energy_output_J", "energy_total_J", "peak_positive_torque",
                                     "peak_negative_torque", "steps_over_limit")} for k in s}
    r2 = s["scheme2"]
    ref_pos = max(s["scheme1"]["peak_positive_torque"], r2["peak_positive_torque"])
    ref_neg = max(-s["scheme1"]["peak_negative_torque"], -r2["peak_negative_torque"])
    for k in ("paper_gpm", "energy_zone", "energy_optimum"):
        rows[k]["saving_vs_scheme2_percent"] = 100 * (1 - s[k]["energy_total_J"] / r2["energy_total_J"])
        rows[k]["peak_positive_reduction_percent"] = 100 * (1 - s[k]["peak_positive_torque"] / ref_pos)
        rows[k]["peak_negative_reduction_percent"] = 100 * (1 + s[k]["peak_negative_torque"] / ref_neg)
    return {"calibration": cal, "duration_s": float(run.time[-1]), "rows": rows}


# --- Table 3 against the stopping tolerance ---------------------------------------------------------------
TABLE3_TOLERANCES = (1e-3, 1e-4, 1e-6)  # 1e-8 (the library default) is the main reproduction run


def table3(base="paper-4pcw", overrides=None, tolerances=TABLE3_TOLERANCES, duration=None, delta=0.01,
           progress=True) -> list:
    """Mean GPM iterations per step of the paper criterion from the three starts, per stopping tolerance
    (||Z Z^T grad H||_inf <= tolerance; the paper gives no tolerance, so Table 3 is only defined up to it)."""
    from allocator.trajectory import PaperTrajectory, trajectory_states

    robot = _robot(base, overrides)
    speed = float((overrides or {}).get("speed") or 1.0)
    st = trajectory_states(robot, PaperTrajectory(speed), duration=duration)
    rows = []
    for tol in tolerances:
        run = run_scenario(robot, speed, duration, delta=delta, tolerance=tol, schemes=("scheme2", "paper_gpm"),
                           iterations=True, progress=progress, desc=f"table 3, tol {tol:g}", states=st)
        s = scheme_summary(run, "paper_gpm")
        rows.append({"tolerance": tol, **{k: float(np.nanmean(v)) for k, v in run.iterations.items()},
                     "max_iterations": {k: float(np.nanmax(v)) for k, v in run.iterations.items()},
                     "paper_gpm_total_J": s["energy_total_J"],
                     "max_start_disagreement": max(run.start_disagreement.values())})
    return rows


# --- outputs ----------------------------------------------------------------------------------------------
def figure(study: dict, path: str) -> None:
    from .reproduce import COLORS, LABELS, _plt

    plt = _plt()
    names = list(study)
    metrics = (("saving_vs_scheme2_percent", "total-energy saving\nvs Scheme 2 [%]"),
               ("peak_positive_reduction_percent", "positive peak\nreduction [%]"),
               ("peak_negative_reduction_percent", "negative peak\nreduction [%]"))
    paper_ref = (PAPER["table2"]["total_saving_percent"], PAPER["peak_reduction_percent"]["positive"],
                 PAPER["peak_reduction_percent"]["negative"])
    fig, axes = plt.subplots(len(metrics) + 1, len(names), figsize=(2.6 * len(names), 9), squeeze=False)
    for j, p in enumerate(names):
        xs = [pt["value"] for pt in study[p]]
        for i, (m, label) in enumerate(metrics):
            ax = axes[i, j]
            for opt in ("paper_gpm", "energy_optimum"):
                ys = [pt[opt][m] if opt in pt else np.nan for pt in study[p]]
                ax.plot(xs, ys, "o-", color=COLORS[opt], ms=3, lw=1, label=LABELS[opt])
            ax.axhline(0, color="k", lw=0.5)
            ax.axhline(paper_ref[i], color="grey", ls="--", lw=0.8)
            if j == 0:
                ax.set_ylabel(label, fontsize=8)
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
        ax = axes[-1, j]
        ax.semilogy(xs, [pt["scheme1_total_J"] for pt in study[p]], "o-", color=COLORS["scheme1"], ms=3, lw=1)
        ax.axhline(PAPER["table2"]["scheme1"]["energy_total_J"], color="r", ls=":", lw=1)
        if j == 0:
            ax.set_ylabel("Scheme 1 total\nenergy [J] (log)", fontsize=8)
        ax.set_xlabel(f"{p} [{SWEEPS[p][1]}]", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        axes[0, j].set_title(p, fontsize=9)
    axes[0, 0].legend(fontsize=6)
    fig.suptitle("Sensitivity of the saving and the peak-torque reduction (grey dashed: the paper's 9.3 %, 11 %, "
                 "6 %; red dotted: its Scheme 1 total, 1.38e4 J)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=70)
    plt.close(fig)


def markdown(study: dict, calibrations: list, predictions: list, table3_rows=()) -> str:
    lines = ["| parameter | value | Scheme 1 total [J] | GPM saving vs S2 [%] | optimum saving vs S2 [%] | "
             "GPM peak+ red. [%] | GPM peak- red. [%] | optimum peak+ red. [%] | optimum peak- red. [%] | "
             "steps over limit (schemes / GPM / optimum) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for p, pts in study.items():
        for pt in pts:
            g, o = pt.get("paper_gpm", {}), pt.get("energy_optimum", {})
            lines.append(f"| {p} | {pt['value']:g} | {pt['scheme1_total_J']:.4g} | "
                         f"{g.get('saving_vs_scheme2_percent', float('nan')):.2f} | "
                         f"{o.get('saving_vs_scheme2_percent', float('nan')):.2f} | "
                         f"{g.get('peak_positive_reduction_percent', float('nan')):.1f} | "
                         f"{g.get('peak_negative_reduction_percent', float('nan')):.1f} | "
                         f"{o.get('peak_positive_reduction_percent', float('nan')):.1f} | "
                         f"{o.get('peak_negative_reduction_percent', float('nan')):.1f} | "
                         f"{pt['scheme_steps_over_limit']} / {g.get('steps_over_limit', '-')} / "
                         f"{o.get('steps_over_limit', '-')} |")
    lines += ["", "Calibration of one unknown alone to Scheme 1's total energy (the paper's 1.38e4 J):", "",
              "| parameter | value needed | Scheme 1 loss [J] (paper 8.37e3) |", "|---|---|---|"]
    for c in calibrations:
        if c["reached"]:
            lines.append(f"| {c['parameter']} | {c['value']:.4g} | {c['scheme1_loss_J']:.4g} |")
        else:
            lines.append(f"| {c['parameter']} | not reached in [{c['bracket'][0]:g}, {c['bracket'][1]:g}] "
                         f"(energy {c['energy_at_bracket_J'][1]:.3g} J at the top) | - |")
    for pr in predictions:
        c = pr["calibration"]
        lines += ["", f"Prediction at {c['parameter']} = {c['value']:.4g} (calibrated on Scheme 1's total only; "
                      f"{pr['duration_s']:.1f} s):", "",
                  "| scheme | loss [J] | output [J] | total [J] | peak+ [N m] | peak- [N m] | steps over limit | "
                  "saving vs S2 [%] |", "|---|---|---|---|---|---|---|---|"]
        for k, r in pr["rows"].items():
            lines.append(f"| {k} | {r['energy_loss_J']:.4g} | {r['energy_output_J']:.4g} | {r['energy_total_J']:.4g} "
                         f"| {r['peak_positive_torque']:.3f} | {r['peak_negative_torque']:.3f} | "
                         f"{r['steps_over_limit']} | {r.get('saving_vs_scheme2_percent', float('nan')):.2f} |")
    if table3_rows:
        lines += ["", "Table 3 against the GPM stopping tolerance (mean iterations per step; paper: 79.24 / 19.57 / "
                      "4.86):", "", "| tolerance | all_ones | pseudo_inverse | warm_start | GPM total [J] | "
                      "max start disagreement [N m] |", "|---|---|---|---|---|---|"]
        for r in table3_rows:
            lines.append(f"| {r['tolerance']:g} | {r['all_ones']:.2f} | {r['pseudo_inverse']:.2f} | "
                         f"{r['warm_start']:.2f} | {r['paper_gpm_total_J']:.6g} | {r['max_start_disagreement']:.2g} |")
    return "\n".join(lines) + "\n"


def run_study(out: str, base="paper-4pcw", overrides=None, duration=None, sweeps=None, delta=0.01,
              exact_backend="clarabel", progress=True, quick=False, calibrate_keys=None, predict_keys=None,
              tolerances=None) -> dict:
    """The sweeps, the calibrations and the predictions; writes sensitivity.{json,md,png} into out."""
    os.makedirs(out, exist_ok=True)
    if quick and sweeps is None:
        sweeps = ["speed", "rolling_coulomb"]
    study = sweep(base, overrides, sweeps, duration, delta, exact_backend, progress,
                  checkpoint=os.path.join(out, "sweeps_partial.json"))
    # in a shortened run the target is scaled by the fraction of the trajectory run (a smoke test only)
    target = PAPER["table2"]["scheme1"]["energy_total_J"]
    if duration is not None:
        target *= min(duration, PAPER["duration_s"]) / PAPER["duration_s"]
    keys = calibrate_keys or (["speed", "rolling_coulomb"] if quick else list(CALIBRATION))
    calibrations = [calibrate(k, target, base, overrides, duration) for k in keys]
    pkeys = predict_keys or (["rolling_coulomb"] if quick else ["speed", "rolling_coulomb", "rolling_viscous"])
    predictions = [predict(c, base, overrides, duration, delta, exact_backend, progress)
                   for c in calibrations if c["reached"] and c["parameter"] in pkeys]
    tolerances = tolerances if tolerances is not None else ((1e-4,) if quick else TABLE3_TOLERANCES)
    t3 = table3(base, overrides, tolerances, duration, delta, progress) if tolerances else []
    return write_study(out, study, calibrations, predictions, t3, target, duration)


def write_study(out, study, calibrations, predictions, t3, target, duration) -> dict:
    """sensitivity.json, sensitivity.md and sensitivity.png into out."""
    os.makedirs(out, exist_ok=True)
    figure(study, os.path.join(out, "sensitivity.png"))
    res = {"sweeps": study, "table3": t3, "ranges": {p: {"values": SWEEPS[p][0], "unit": SWEEPS[p][1],
                                                         "why": SWEEPS[p][2]} for p in study},
           "calibration_target_J": target, "calibrations": calibrations, "predictions": predictions,
           "paper": PAPER, "duration": duration}
    with open(os.path.join(out, "sensitivity.json"), "w") as fh:
        json.dump(res, fh, indent=2)
    text = markdown(study, calibrations, predictions, t3)
    with open(os.path.join(out, "sensitivity.md"), "w") as fh:
        fh.write(text)
    print(text)
    return res
