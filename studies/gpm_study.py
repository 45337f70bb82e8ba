"""The GPM iteration study on the paper scenario (issue 3; the paper's Table 3).

Along the whole trajectory of Eq. 41 (1257 steps of 0.1 s on `paper-4pcw`), for the `paper` criterion (and
`energy_zone`):
- mean and max `gpm` iterations per step for each starting point (all ones, Scheme 2 projected, previous
  step projected by Eq. 40 = warm start), beside Table 3's 79.24 / 19.57 / 4.86;
- `newton` iterations for the same starts;
- per-call time (median, p99) of `gpm` and `newton`: the backend's solve alone and the whole
  solve_with() call (polish, KKT check);
- a tolerance sweep of the warm-started `gpm`: the tolerance at which it reaches <= 4.86 mean iterations and
  the relative objective gap to `newton` (at its own tight tolerance) there;
- the conditioning of the reduced Hessian Z^T diag(H'') Z at the optimum along the trajectory, which bounds
  steepest descent's rate ((kappa - 1)/(kappa + 1))^2 per exact line search.

Use study(...) -> dict from code (the benchmark calls it), or `pcw-allocator gpm-study` / `python -m
studies.gpm_study` through configure(parser) / run(args).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time

import numpy as np

from studies import outputs

PAPER_TABLE3 = {"all_ones": 79.24, "pseudo_inverse": 19.57, "warm_start": 4.86}
STARTS = ("all_ones", "pseudo_inverse", "warm_start")
DEFAULT_TOLERANCES = (1e-1, 3e-2, 1e-2, 3e-3, 1e-3, 3e-4, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8)
REFERENCE_TOLERANCE = 1e-12  # newton's tolerance for the reference optimum


def scenario(robot="paper-4pcw", speed: float = 1.0, steps: int | None = None):
    """(robot, states) of the paper scenario, optionally only the first `steps` steps."""
    from allocator.robot import load_robot
    from allocator.trajectory import PaperTrajectory, trajectory_states

    robot = load_robot(robot)
    states = trajectory_states(robot, PaperTrajectory(speed=speed))
    if steps is not None:
        states = dataclasses.replace(states, **{f.name: getattr(states, f.name)[:steps]
                                                for f in dataclasses.fields(states)})
    return robot, states


def problems(robot, states, criterion: str, **options):
    """The allocation problem of every step (built once; starts and warm starts are set per run)."""
    from allocator.interface import build_problem, make_options

    opts = make_options(**options)
    return [build_problem(robot, states.steering[k], states.wrench[k], states.joint_velocity[k], criterion,
                          options=opts) for k in range(len(states))]


def run_chain(backend, probs, start: str, tolerance: float | None = None, max_iterations: int | None = None,
              repeats: int = 1, preconditioner: str | None = None):
    """Solve every step with one backend and start rule; the warm start chains each step's result.

    Returns dict of arrays: iterations, solve_ms (backend only), call_ms (solve_with), objective, torques,
    status. With repeats > 1 each step is solved that many times and the least time is kept (the solves
    are deterministic): robust against other processes on a shared machine.
    """
    from allocator.interface import solve_with

    n = len(probs)
    its = np.zeros(n, dtype=int)
    solve_ms, call_ms, obj = np.zeros(n), np.zeros(n), np.zeros(n)
    taus = np.zeros((n, probs[0].m))
    status = []
    prev = None
    for k, p in enumerate(probs):
        changes = {"start": start if (start != "warm_start" or prev is not None) else "pseudo_inverse"}
        if tolerance is not None:
            changes["tolerance"] = tolerance
        if max_iterations is not None:
            changes["max_iterations"] = max_iterations
        if preconditioner is not None:
            changes["preconditioner"] = preconditioner
        p = dataclasses.replace(p, options=dataclasses.replace(p.options, **changes),
                                warm_start=prev if start == "warm_start" else None)
        call_ms[k] = solve_ms[k] = np.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            res = solve_with(backend, backend.name, p)
            call_ms[k] = min(call_ms[k], (time.perf_counter() - t0) * 1e3)
            solve_ms[k] = min(solve_ms[k], res.solve_time_ms)
        its[k] = res.iterations if res.iterations is not None else -1
        obj[k] = res.objective
        taus[k] = res.torques
        status.append(res.status if not res.message else f"{res.status}: {res.message}")
        prev = res.torques
    return {"iterations": its, "solve_ms": solve_ms, "call_ms": call_ms, "objective": obj, "torques": taus,
            "status": status}


def _stats(its):
    its = np.asarray(its)
    return {"mean": float(np.mean(its)), "max": int(np.max(its)), "median": float(np.median(its))}


def _times(ms):
    ms = np.asarray(ms)
    return {"median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99))}


def reduced_hessian_condition(probs, torques):
    """kappa(Z^T diag(H''(tau_k)) Z) per step (Z: null space of C_k^T; inf where not positive definite)."""
    from solvers.nullspace import NullSpace

    kappa = np.zeros(len(probs))
    for k, (p, tau) in enumerate(zip(probs, torques)):
        Z = NullSpace(p.C, p.wrench).basis
        h = p.criterion.hessian_diagonal(tau)
        w = np.linalg.eigvalsh(Z.T @ (h[:, None] * Z))
        kappa[k] = w[-1] / w[0] if w[0] > 0 else np.inf
    return kappa


def _rel_gap(obj, ref):
    return np.abs(obj - ref) / np.maximum(np.abs(ref), 1e-300)


def study(criteria=("paper", "energy_zone"), steps: int | None = None, tolerance: float = 1e-8,
          tolerances=DEFAULT_TOLERANCES, starts=STARTS, robot="paper-4pcw", speed: float = 1.0,
          max_iterations: int = 5000, delta: float | None = None, timing_repeats: int = 3,
          progress=None) -> dict:
    """Run the study; returns a JSON-able dict (see the module docstring). steps=None: whole trajectory;
    delta: the smoothing width (None: the default 0.01 N m; the paper's own smoothing is 0.1)."""
    from solvers import gpm, newton

    robot, states = scenario(robot, speed, steps)
    G, N = gpm.create(), newton.create()
    out = {"robot": robot.name if hasattr(robot, "name") else str(robot), "steps": len(states),
           "speed": speed, "tolerance": tolerance, "max_iterations": max_iterations, "delta": delta,
           "paper_table3": PAPER_TABLE3, "criteria": {}}
    say = progress or (lambda msg: None)
    for crit in criteria:
        # gpm here is the paper's plain method (preconditioner "none"); newton ignores the option
        probs = problems(robot, states, crit, max_iterations=max_iterations, delta=delta, preconditioner="none")
        c = out["criteria"][crit] = {"gpm": {}, "newton": {}}
        ref = run_chain(N, probs, "warm_start", tolerance=REFERENCE_TOLERANCE)
        say(f"{crit}: newton reference done")
        c["reference"] = {"backend": "newton", "start": "warm_start", "tolerance": REFERENCE_TOLERANCE,
                          "iterations": _stats(ref["iterations"])}
        for start in starts:
            for name, B in (("gpm", G), ("newton", N)):
                r = run_chain(B, probs, start, tolerance=tolerance)
                gap = _rel_gap(r["objective"], ref["objective"])
                capped = sum(1 for s in r["status"] if "cap" in s or "stalled" in s or "limit" in s)
                c[name][start] = {"iterations": _stats(r["iterations"]), "backend_time": _times(r["solve_ms"]),
                                  "call_time": _times(r["call_ms"]), "max_rel_objective_gap": float(np.max(gap)),
                                  "capped_steps": capped,
                                  "max_wrench_residual": float(np.max([np.max(np.abs(p.C.T @ t - p.wrench))
                                                                       for p, t in zip(probs, r["torques"])]))}
                say(f"{crit}: {name} {start}: mean {c[name][start]['iterations']['mean']:.2f} iterations")
        c["timing"] = {"repeats": timing_repeats, "start": "warm_start", "tolerance": tolerance}
        for name, B in (("gpm", G), ("newton", N)):
            r = run_chain(B, probs, "warm_start", tolerance=tolerance, repeats=timing_repeats)
            c["timing"][name] = {"backend": _times(r["solve_ms"]), "call": _times(r["call_ms"]),
                                 "mean_iterations": float(np.mean(r["iterations"]))}
        say(f"{crit}: timing done")
        sweep = []
        for tol in tolerances:
            r = run_chain(G, probs, "warm_start", tolerance=tol)
            gap = _rel_gap(r["objective"], ref["objective"])
            row = {"tolerance": tol, **{f"iterations_{k}": v for k, v in _stats(r["iterations"]).items()},
                   "max_rel_objective_gap": float(np.max(gap)), "mean_rel_objective_gap": float(np.mean(gap)),
                   "matches_newton_1e-6": bool(np.max(gap) <= 1e-6)}
            sweep.append(row)
            say(f"{crit}: warm gpm tol {tol:g}: mean {row['iterations_mean']:.2f}, "
                f"gap {row['max_rel_objective_gap']:.2e}")
        c["warm_start_sweep"] = sweep
        ok = [row for row in sweep if row["iterations_mean"] <= PAPER_TABLE3["warm_start"]]
        tightest = min(ok, key=lambda row: row["tolerance"]) if ok else None
        c["table3_warm_tolerance"] = tightest  # the tightest tolerance at which warm gpm needs <= 4.86
        if tightest is not None:
            # Table 3 again at that tolerance: every start, so the ratios can be set beside the paper's
            at = c["table3_at_warm_tolerance"] = {"tolerance": tightest["tolerance"]}
            for start in starts:
                r = run_chain(G, probs, start, tolerance=tightest["tolerance"])
                at[start] = {**_stats(r["iterations"]),
                             "max_rel_objective_gap": float(np.max(_rel_gap(r["objective"], ref["objective"])))}
        matched = [row for row in sweep if row["matches_newton_1e-6"]]
        c["loosest_tolerance_matching_newton"] = max(matched, key=lambda row: row["tolerance"]) if matched else None
        kappa = reduced_hessian_condition(probs, ref["torques"])
        finite = kappa[np.isfinite(kappa)]
        rate = ((finite - 1) / (finite + 1)) ** 2
        c["reduced_hessian_condition"] = {
            "median": float(np.median(finite)), "p90": float(np.percentile(finite, 90)),
            "max": float(np.max(finite)), "min": float(np.min(finite)),
            "not_positive_definite_steps": int(np.sum(~np.isfinite(kappa))),
            # steepest descent with exact line search shrinks H - H* by at most rate per iteration; the
            # iterations to shrink it by 1e-6 at the median conditioning:
            "median_sd_rate": float(np.median(rate)),
            "median_sd_iterations_per_1e-6": float(math.log(1e-6) / math.log(max(np.median(rate), 1e-300)))
            if np.median(rate) > 0 else 0.0,
            "in_smoothing_zone_fraction": float(np.mean(np.abs(ref["torques"]) < probs[0].criterion.delta)),
        }
    return out


WIDTHS = (0.1, 0.01)  # the paper's smoothing width and the spec's
VARIANTS = {"gpm_plain": ("gpm", "none"), "gpm_scaled": ("gpm", "diagonal"), "newton": ("newton", None)}


def side_by_side(criteria=("paper", "energy_zone"), deltas=WIDTHS, steps: int | None = None,
                 tolerance: float = 1e-8, starts=STARTS, robot="paper-4pcw", speed: float = 1.0,
                 max_iterations: int = 5000, progress=None) -> dict:
    """Table 3 with plain gpm (the paper's method, preconditioner "none"), scaled gpm ("diagonal") and
    newton side by side: mean / p99 / max iterations per step for each starting point and smoothing width,
    and the largest relative objective gap to the newton reference (tolerance 1e-12, warm-started)."""
    from solvers import gpm, newton

    robot, states = scenario(robot, speed, steps)
    backends = {"gpm": gpm.create(), "newton": newton.create()}
    say = progress or (lambda msg: None)
    out = {"robot": robot.name, "steps": len(states), "speed": speed, "tolerance": tolerance,
           "max_iterations": max_iterations, "paper_table3": PAPER_TABLE3, "widths": {}}
    for delta in deltas:
        w = out["widths"][f"{delta:g}"] = {}
        for crit in criteria:
            probs = problems(robot, states, crit, max_iterations=max_iterations, delta=delta)
            ref = run_chain(backends["newton"], probs, "warm_start", tolerance=REFERENCE_TOLERANCE)
            c = w[crit] = {}
            for start in starts:
                row = c[start] = {"paper": PAPER_TABLE3[start]}
                for name, (backend, pre) in VARIANTS.items():
                    r = run_chain(backends[backend], probs, start, tolerance=tolerance, preconditioner=pre)
                    its = r["iterations"]
                    row[name] = {"mean": float(np.mean(its)), "p99": float(np.percentile(its, 99)),
                                 "max": int(np.max(its)),
                                 "max_rel_objective_gap": float(np.max(_rel_gap(r["objective"], ref["objective"]))),
                                 "capped_steps": sum(1 for s in r["status"] if "cap" in s or "stalled" in s)}
                say(f"delta {delta:g} {crit} {start}: " + ", ".join(
                    f"{n} {row[n]['mean']:.2f}" for n in VARIANTS))
    return out


def side_by_side_summary(res: dict) -> str:
    lines = [f"Table 3 side by side: {res['robot']}, {res['steps']} steps, speed {res['speed']}, tolerance "
             f"{res['tolerance']:g}; mean / p99 / max iterations per step; gap = largest relative objective gap "
             f"to newton at 1e-12"]
    for delta, w in res["widths"].items():
        for crit, c in w.items():
            lines.append(f"\n[delta {delta}, {crit}]")
            lines.append(f"{'start':<16}{'paper':>7}  " + "  ".join(f"{n:>24}" for n in VARIANTS))
            for start, row in c.items():
                cells = "  ".join(f"{row[n]['mean']:>8.2f}/{row[n]['p99']:>5.0f}/{row[n]['max']:>4d} "
                                  f"{row[n]['max_rel_objective_gap']:>5.0e}" for n in VARIANTS)
                lines.append(f"{start:<16}{row['paper']:>7.2f}  {cells}")
    return "\n".join(lines)


def plot_side_by_side(res: dict, path: str) -> str:
    """Bar chart: mean iterations per step by start, plain / scaled gpm / newton / the paper's Table 3, one
    panel per (width, criterion); log scale."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [(d, c) for d, w in res["widths"].items() for c in w]
    fig, axes = plt.subplots(1, len(panels), figsize=(3.6 * len(panels), 3.6), sharey=True, squeeze=False)
    colors = {"paper": "0.6", "gpm_plain": "tab:red", "gpm_scaled": "tab:green", "newton": "tab:blue"}
    labels = {"paper": "paper Table 3", "gpm_plain": "gpm plain (none)", "gpm_scaled": "gpm scaled (diagonal)",
              "newton": "newton"}
    for ax, (delta, crit) in zip(axes[0], panels):
        c = res["widths"][delta][crit]
        starts = list(c)
        x = np.arange(len(starts))
        for i, name in enumerate(("paper", *VARIANTS)):
            vals = [c[s][name] if name == "paper" else c[s][name]["mean"] for s in starts]
            ax.bar(x + (i - 1.5) * 0.2, np.maximum(vals, 1e-2), 0.2, color=colors[name], label=labels[name])
        ax.set_xticks(x, [s.replace("_", " ") for s in starts], fontsize=8)
        ax.set_yscale("log")
        ax.set_title(f"{crit}, delta = {delta} N m", fontsize=9)
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].set_ylabel("mean iterations per step")
    axes[0][0].legend(fontsize=7)
    fig.suptitle(f"GPM iterations per step along the paper trajectory ({res['steps']} steps, tolerance "
                 f"{res['tolerance']:g})", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _summary(res: dict) -> str:
    lines = [f"GPM iteration study: {res['robot']}, {res['steps']} steps, speed {res['speed']}, "
             f"smoothing delta {res['delta'] if res['delta'] is not None else 'default (0.01)'}, "
             f"tolerance {res['tolerance']:g} (||Z Z^T grad H||_inf)"]
    for crit, c in res["criteria"].items():
        lines.append(f"\n[{crit}]")
        lines.append(f"{'start':<16}{'paper':>8}{'gpm mean':>10}{'gpm max':>9}{'newton mean':>13}{'newton max':>12}"
                     f"{'gpm med/p99 ms*':>18}{'newton med/p99 ms*':>20}")
        for start in c["gpm"]:
            g, n = c["gpm"][start], c["newton"][start]
            lines.append(f"{start:<16}{PAPER_TABLE3[start]:>8.2f}{g['iterations']['mean']:>10.2f}"
                         f"{g['iterations']['max']:>9d}{n['iterations']['mean']:>13.2f}{n['iterations']['max']:>12d}"
                         f"{g['backend_time']['median_ms']:>9.3f}/{g['backend_time']['p99_ms']:<8.3f}"
                         f"{n['backend_time']['median_ms']:>11.3f}/{n['backend_time']['p99_ms']:<8.3f}")
            if g["capped_steps"] or n["capped_steps"]:
                lines.append(f"{'':16}capped steps: gpm {g['capped_steps']}, newton {n['capped_steps']}")
        t = c["timing"]
        lines.append(f"per-call time, warm start, tolerance {t['tolerance']:g}, least of {t['repeats']} per step: "
                     + "; ".join(f"{b} backend {t[b]['backend']['median_ms']:.3f} / "
                                 f"{t[b]['backend']['p99_ms']:.3f} ms, "
                                 f"whole solve_with {t[b]['call']['median_ms']:.3f} / {t[b]['call']['p99_ms']:.3f} ms "
                                 f"(median / p99)" for b in ("gpm", "newton")))
        lines.append("(* single-shot backend times of those runs; see the per-call time line for robust ones)")
        lines.append("warm-started gpm by tolerance: tol, mean/max iterations, max relative objective gap to newton")
        for row in c["warm_start_sweep"]:
            lines.append(f"  {row['tolerance']:<8g} {row['iterations_mean']:>8.2f} {row['iterations_max']:>6d} "
                         f"{row['max_rel_objective_gap']:>10.2e}")
        t = c["table3_warm_tolerance"]
        lines.append("tightest tolerance with <= 4.86 mean iterations: "
                     + (f"{t['tolerance']:g} (gap {t['max_rel_objective_gap']:.2e}, "
                        f"{'matches' if t['matches_newton_1e-6'] else 'does NOT match'} newton to 1e-6)"
                        if t else "none"))
        if "table3_at_warm_tolerance" in c:
            at = c["table3_at_warm_tolerance"]
            lines.append(f"gpm at tolerance {at['tolerance']:g}: " + ", ".join(
                f"{s} {at[s]['mean']:.2f} mean / {at[s]['max']} max (paper {PAPER_TABLE3[s]})" for s in at
                if s != "tolerance"))
        m = c["loosest_tolerance_matching_newton"]
        lines.append("loosest tolerance matching newton to 1e-6: "
                     + (f"{m['tolerance']:g} ({m['iterations_mean']:.2f} mean iterations)" if m else "none"))
        k = c["reduced_hessian_condition"]
        lines.append(f"cond(Z^T H Z) at the optimum: median {k['median']:.1f}, p90 {k['p90']:.1f}, max {k['max']:.1f}, "
                     f"min {k['min']:.2f}; steepest-descent rate at the median {k['median_sd_rate']:.4f} -> "
                     f"{k['median_sd_iterations_per_1e-6']:.0f} iterations per 1e-6 in H - H*; "
                     f"{100 * k['in_smoothing_zone_fraction']:.0f}% of optimal torques inside the smoothing zone")
    return "\n".join(lines)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--criteria", default="paper,energy_zone", help="comma-separated criteria")
    parser.add_argument("--steps", type=int, default=None, help="first N steps only (default: all 1257)")
    parser.add_argument("--tolerance", type=float, default=1e-8, help="tolerance of the start comparison")
    parser.add_argument("--deltas", default=",".join(f"{d:g}" for d in WIDTHS),
                        help="smoothing widths of the side-by-side table (default 0.1,0.01)")
    parser.add_argument("--detail", action="store_true",
                        help="also the detailed study of plain gpm at --delta (tolerance sweep, timing, "
                             "conditioning; about 15 min of one core on the whole trajectory)")
    parser.add_argument("--tolerances", default=",".join(f"{t:g}" for t in DEFAULT_TOLERANCES),
                        help="tolerances of the warm-start sweep (--detail)")
    parser.add_argument("--speed", type=float, default=1.0, help="trajectory speed factor k")
    parser.add_argument("--max-iterations", type=int, default=5000)
    parser.add_argument("--delta", type=float, default=None, help="--detail: smoothing width (default 0.01; paper 0.1)")
    parser.add_argument("--timing-repeats", type=int, default=3, help="--detail: solves per step for the timing runs")
    outputs.add_arguments(parser, "gpm-study", "docs/figures/gpm_plain_vs_scaled.png")


def run(args) -> int:
    import sys

    say = lambda msg: print(msg, file=sys.stderr, flush=True)  # noqa: E731
    out = outputs.out_dir(args, "gpm-study")
    criteria = tuple(c for c in args.criteria.split(",") if c)
    res = {"side_by_side": side_by_side(criteria=criteria, deltas=tuple(float(d) for d in args.deltas.split(",") if d),
                                        steps=args.steps, tolerance=args.tolerance, speed=args.speed,
                                        max_iterations=args.max_iterations, progress=say)}
    print(side_by_side_summary(res["side_by_side"]))
    figure = out / "gpm_plain_vs_scaled.png"
    print(f"(figure written to {plot_side_by_side(res['side_by_side'], str(figure))})", file=sys.stderr)
    if outputs.updating_docs(args):
        outputs.publish(figure, "figures", figure.name)
    if args.detail:
        res["detail"] = study(criteria=criteria, steps=args.steps, tolerance=args.tolerance,
                              tolerances=tuple(float(t) for t in args.tolerances.split(",") if t),
                              speed=args.speed, max_iterations=args.max_iterations, delta=args.delta,
                              timing_repeats=args.timing_repeats, progress=say)
        print()
        print(_summary(res["detail"]))
    with open(out / "gpm_study.json", "w") as fh:
        json.dump(res, fh, indent=1)
    return 0


if __name__ == "__main__":
    p = argparse.ArgumentParser(prog="python -m studies.gpm_study", description=__doc__.split("\n")[0])
    configure(p)
    raise SystemExit(run(p.parse_args()))
