"""Scaled GPM along the paper trajectory (issue 18): iterations and per-step time against newton and osqp.

`measure(quick)` runs, for each smoothing width (0.1, the paper's, and 0.01, the spec's) and each criterion
(`energy`, `energy_zone`), one warm-started `Allocator` per backend variant over the paper trajectory
(`trajectory_states(load_robot("paper-4pcw"))`, stepped in order, so every step warm-starts from the one
before, docs/spec.md section 8):

- `gpm` scaled (options.preconditioner = "diagonal", the default), `gpm` plain ("none", the paper's),
  `newton` and `osqp`, all at their default options (tolerance 1e-8);
- the reference optimum: `newton` at tolerance 1e-12 (warm-started the same way);
- per variant: mean / p99 / max iterations per step, per-step time (the result's solve_time_ms: backend
  solve plus the shared checks; median and p99), the largest relative objective gap to the reference and
  the share of steps within 1e-6 of it.

Targets (issue 18): scaled gpm <= 10 iterations per step (mean) at delta = 0.01 and <= 3 at delta = 0.1, for
both criteria, with every step within 1e-6 relative objective of the newton optimum (an iteration count is
only worth something at that accuracy). `quick` uses the first QUICK_STEPS steps instead of all 1257.

`pcw-allocator bench` calls measure(); `python -m studies.bench_gpm [--quick] [--json FILE]` prints it.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

DELTAS = (0.1, 0.01)
CRITERIA = ("energy", "energy_zone")
QUICK_STEPS = 300
ACCURACY = 1e-6  # relative objective gap to the newton optimum
REFERENCE_TOLERANCE = 1e-12
GOALS = {0.01: 10.0, 0.1: 3.0}  # mean scaled-gpm iterations per step (issue 18)
VARIANTS = {  # name -> (backend, options)
    "gpm_scaled": ("gpm", {"preconditioner": "diagonal"}),
    "gpm_plain": ("gpm", {"preconditioner": "none"}),
    "newton": ("newton", {}),
    "osqp": ("osqp", {}),
}


def _chain(robot, states, criterion, backend, steps, **options):
    """Step one Allocator over the first `steps` states; per-step iterations, ms, objectives, messages."""
    from allocator import Allocator

    alloc = Allocator(robot, criterion, backend, **options)
    scaled = backend == "gpm" and alloc.options.preconditioner == "diagonal"
    probe = None
    if scaled:
        from solvers import gpm
        probe = gpm.create()
    its, ms, obj, unconverged, metrics = [], [], [], 0, []
    for k in range(steps):
        t0 = time.perf_counter()
        problem = alloc.problem(states.steering[k], states.wrench[k], states.joint_velocity[k])
        r = alloc.solve(problem)
        wall = (time.perf_counter() - t0) * 1e3
        if probe is not None:  # untimed: how often the metric was taken (1 + refreshes) on this step
            sol = probe.solve(problem)
            metrics.append(0 if sol.iterations == 0 else 1 + sol.info.get("metric_refreshes", 0))
        its.append(-1 if r.iterations is None else int(r.iterations))
        ms.append(min(wall, r.solve_time_ms) if r.solve_time_ms > 0 else wall)
        obj.append(r.objective)
        unconverged += not r.converged
    return {"iterations": np.array(its), "ms": np.array(ms), "objective": np.array(obj),
            "unconverged": unconverged, "metric_evaluations": np.array(metrics) if scaled else None}


def _summary(run, ref_obj):
    its, ms = run["iterations"], run["ms"]
    gap = np.abs(run["objective"] - ref_obj) / np.maximum(np.abs(ref_obj), 1e-300)
    out = {"time_median_ms": float(np.median(ms)), "time_p99_ms": float(np.percentile(ms, 99)),
           "max_rel_objective_gap": float(gap.max()),
           "steps_within_accuracy": float(np.mean(gap <= ACCURACY)), "unconverged_steps": run["unconverged"]}
    if run.get("metric_evaluations") is not None:
        m = run["metric_evaluations"]
        # metric evaluations per iteration: 1.0 would be Newton's count of Hessian evaluations
        out["metric_evaluations_mean"] = float(m.mean())
        out["metric_evaluations_per_iteration"] = float(m.sum() / max(its.sum(), 1))
        out["iterations_after_first_mean"] = float(np.maximum(its - 1, 0).mean())
    if its.min() >= 0:
        out.update({"iterations_mean": float(its.mean()), "iterations_p99": float(np.percentile(its, 99)),
                    "iterations_max": int(its.max())})
    return out


def measure(quick: bool = False, variants=tuple(VARIANTS), log=None) -> dict:
    """Run the measurement (module docstring); returns a JSON-able dict with "targets" and "runs"."""
    from allocator.backends import backend_specs
    from allocator.robot import load_robot
    from allocator.trajectory import trajectory_states

    say = log or (lambda msg: None)
    robot = load_robot("paper-4pcw")
    states = trajectory_states(robot)
    steps = min(QUICK_STEPS, len(states.time)) if quick else len(states.time)
    installed = set(backend_specs(include_missing=False))
    t_start = time.perf_counter()
    runs = []
    for delta in DELTAS:
        for crit in CRITERIA:
            ref = _chain(robot, states, crit, "newton", steps, delta=delta, tolerance=REFERENCE_TOLERANCE)
            row = {"delta": delta, "criterion": crit, "steps": steps, "variants": {}}
            for name in variants:
                backend, opts = VARIANTS[name]
                if backend not in installed:
                    continue
                row["variants"][name] = s = _summary(_chain(robot, states, crit, backend, steps, delta=delta,
                                                            **opts), ref["objective"])
                say(f"delta {delta:g} {crit:12s} {name:10s} " + ", ".join(
                    f"{k} {v:.4g}" for k, v in s.items() if isinstance(v, float)))
            runs.append(row)
    targets = []
    for delta in DELTAS:
        rows = [r for r in runs if r["delta"] == delta and "gpm_scaled" in r["variants"]]
        if not rows:
            continue
        worst = max(rows, key=lambda r: r["variants"]["gpm_scaled"]["iterations_mean"])
        g = worst["variants"]["gpm_scaled"]
        accurate = all(r["variants"]["gpm_scaled"]["max_rel_objective_gap"] <= ACCURACY for r in rows)
        name = "gpm_iterations_per_step" if delta == 0.01 else f"gpm_iterations_per_step_delta_{delta:g}"
        targets.append({
            "name": name, "value": g["iterations_mean"], "goal": GOALS[delta], "op": "<=",
            "description": f"scaled gpm iterations per step (mean), warm-started along the paper trajectory, "
                           f"delta {delta:g}, worst of {'/'.join(CRITERIA)}",
            "met": bool(g["iterations_mean"] <= GOALS[delta] and accurate),
            "unit": "iterations per step (mean, worst criterion)", "delta": delta,
            "criterion": worst["criterion"], "p99": g["iterations_p99"], "max": g["iterations_max"],
            "accurate_to_1e-6": accurate, "steps": steps,
            "per_criterion": {r["criterion"]: {k: r["variants"]["gpm_scaled"][k] for k in
                                               ("iterations_mean", "iterations_p99", "max_rel_objective_gap")}
                              for r in rows},
        })
    gaps = [r["variants"]["gpm_scaled"]["max_rel_objective_gap"] for r in runs if "gpm_scaled" in r["variants"]]
    if gaps:
        targets.append({"name": "gpm_max_rel_objective_gap", "value": max(gaps), "goal": ACCURACY, "op": "<=",
                        "met": bool(max(gaps) <= ACCURACY), "unit": "relative objective gap to newton at 1e-12",
                        "description": "the accuracy the iteration counts are taken at: largest relative "
                                       "objective gap of scaled gpm to the newton optimum over all steps, widths "
                                       "and criteria"})
    return {"targets": targets, "runs": runs, "quick": quick, "steps": steps, "robot": robot.name,
            "accuracy": ACCURACY, "reference": f"newton, tolerance {REFERENCE_TOLERANCE:g}, warm-started",
            "seconds": time.perf_counter() - t_start}


def format_report(res: dict) -> str:
    lines = [f"Scaled GPM along the paper trajectory: {res['robot']}, {res['steps']} steps, warm-started "
             f"Allocators; reference {res['reference']}; per-step time = solve_time_ms (median / p99)"]
    lines.append(f"{'delta':>6} {'criterion':<12} {'variant':<11} {'it mean':>8} {'it p99':>7} {'it max':>7} "
                 f"{'ms med':>8} {'ms p99':>8} {'max gap':>9}")
    for r in res["runs"]:
        for name, s in r["variants"].items():
            it = (f"{s['iterations_mean']:>8.2f} {s['iterations_p99']:>7.1f} {s['iterations_max']:>7d}"
                  if "iterations_mean" in s else f"{'-':>8} {'-':>7} {'-':>7}")
            lines.append(f"{r['delta']:>6g} {r['criterion']:<12} {name:<11} {it} {s['time_median_ms']:>8.3f} "
                         f"{s['time_p99_ms']:>8.3f} {s['max_rel_objective_gap']:>9.1e}")
    for r in res["runs"]:
        s = r["variants"].get("gpm_scaled", {})
        if "metric_evaluations_mean" in s:
            lines.append(f"gpm_scaled delta {r['delta']:g} {r['criterion']}: metric taken "
                         f"{s['metric_evaluations_mean']:.2f} times per step, "
                         f"{s['metric_evaluations_per_iteration']:.2f} per iteration")
    for t in res["targets"]:
        extra = (f"; p99 {t['p99']:.1f}, max {t['max']}, accurate to 1e-6: {t['accurate_to_1e-6']}"
                 if "p99" in t else "")
        lines.append(f"target {t['name']}: {t['value']:.3g} {t['op']} {t['goal']:g} "
                     f"({'met' if t['met'] else 'NOT met'}{extra})")
    return "\n".join(lines)


def main(argv=None) -> int:
    import sys

    p = argparse.ArgumentParser(prog="python -m studies.bench_gpm", description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help=f"first {QUICK_STEPS} steps only")
    p.add_argument("--json", default=None, help="also write the result to this file")
    args = p.parse_args(argv)
    res = measure(args.quick, log=lambda m: print(m, file=sys.stderr, flush=True))
    print(format_report(res))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
