"""Speed of the convex backends on the paper trajectory (issue 4), callable from studies.bench.

- backend_latency(): per-call median / p99 of allocate(..., backend=b) for each backend, stepping along the
  paper trajectory (warm: every backend instance persists across the steps, as in a control loop);
- osqp_overhead(): our osqp backend's call through the allocation interface (solve_with on a problem built
  before the timing) against a bare OSQP solve of the *same* prebuilt matrices (solvers.qp's layout,
  filled for every step before timing; the bare side times update() + solve() only), and allocate() end to
  end, interleaved step by step in rotating order, with the same settings. "ratio" is the overhead the
  backend and the interface add (fill, checks, polish, objective, power); "ratio_allocate" adds the model
  (C, Eq. 33 limits) and input validation.

    python -m studies.bench_solvers [--steps N] [--backends a,b,...] [--profile]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

perf = time.perf_counter


def _summary(seconds) -> dict:
    a = np.asarray(seconds) * 1e3
    return {"n": int(a.size), "median_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)),
            "mean_ms": float(np.mean(a)), "max_ms": float(np.max(a))}


def _paper(robot=None, states=None):
    from allocator.robot import load_robot
    from allocator.trajectory import trajectory_states
    robot = load_robot(robot or "paper-4pcw")
    states = states if states is not None else trajectory_states(robot)
    return robot, states


def backend_latency(robot=None, states=None, backends=None, criterion="energy", steps=300, **options) -> dict:
    """{backend: summary} of allocate() per-call wall time along the paper trajectory (first call excluded)."""
    from allocator.interface import allocate

    from .agreement import available_backends
    robot, states = _paper(robot, states)
    names = backends or available_backends(criterion, options.get("delta", 0.01))
    idx = np.linspace(0, len(states) - 1, min(steps, len(states))).astype(int)
    out = {}
    for name in names:
        times = []
        prev = None
        try:
            for j, k in enumerate(idx):
                t0 = perf()
                r = allocate(robot, states.steering[k], states.wrench[k], states.joint_velocity[k],
                             criterion=criterion, backend=name, warm_start=prev, **options)
                t1 = perf()
                prev = r.torques
                if j > 0:
                    times.append(t1 - t0)
            out[name] = _summary(times)
        except Exception as exc:  # noqa: BLE001
            out[name] = {"error": f"{type(exc).__name__}: {exc}"}
    return out


def osqp_overhead(robot=None, states=None, steps=300) -> dict:
    """Our osqp backend against a bare OSQP update+solve on the same prebuilt matrices, step by step.

    Three calls per step, in an order that rotates from step to step (the later of back-to-back calls runs
    on warmer caches; a fixed order biases the ratio): the bare solve; our backend's call through the
    allocation interface on a problem built before the timing (solve_with: fill, update, solve, accept,
    polish, objective, power: "ratio"); and the whole allocate() from the robot state (also the model's C,
    Eq. 33 limits and input validation, which a bare OSQP user computes too: "ratio_allocate")."""
    import osqp

    from allocator.backends import backend_spec
    from allocator.interface import allocate, build_problem, solve_with
    from solvers.osqp_ import SETTINGS
    from solvers.qp import layout_for

    robot, states = _paper(robot, states)
    idx = np.linspace(0, len(states) - 1, min(steps, len(states))).astype(int)
    problems = [build_problem(robot, states.steering[k], states.wrench[k], states.joint_velocity[k], "energy")
                for k in idx]
    layout = layout_for(problems[0])
    data = [layout.fill(p)[:5] for p in problems]  # prebuilt outside the timing
    bare = osqp.OSQP()
    Px, q, Ax, lo, up = data[0]
    bare.setup(layout.P_matrix(Px), q, layout.A_matrix(Ax), lo, up, **SETTINGS)
    backend = backend_spec("osqp").create()  # a second instance: its own workspace and warm start
    times = {"allocate": [], "backend": [], "bare": []}
    dev = []
    prev = None
    for j, k in enumerate(idx):
        t = {}
        order = ("allocate", "backend", "bare")
        for name in order[j % 3:] + order[:j % 3]:
            t0 = perf()
            if name == "allocate":
                r = allocate(robot, states.steering[k], states.wrench[k], states.joint_velocity[k],
                             criterion="energy", backend="osqp", warm_start=prev)
            elif name == "backend":
                rb = solve_with(backend, "osqp", problems[j])
            else:
                Px, q, Ax, lo, up = data[j]
                if j > 0:
                    bare.update(q=q, l=lo, u=up, Px=Px, Ax=Ax)
                res = bare.solve(raise_error=False)
            t[name] = perf() - t0
        prev = r.torques
        if j > 0:  # the first of each sets up
            for name in order:
                times[name].append(t[name])
            dev.append(float(max(np.max(np.abs(res.x[:robot.m] - r.torques)),
                                 np.max(np.abs(res.x[:robot.m] - rb.torques)))))
    s_all, s_backend, s_bare = (_summary(times[n]) for n in ("allocate", "backend", "bare"))
    return {"method": "bare OSQP (update + solve) on solvers.qp's matrices prebuilt per step, same settings; "
                      "ours = solve_with(osqp backend, problem built before the timing); also allocate() end to "
                      "end; the three interleaved step by step in rotating order",
            "steps": len(times["bare"]), "ours": s_backend, "bare": s_bare, "allocate": s_all,
            "ratio": s_backend["median_ms"] / s_bare["median_ms"],
            "ratio_p99": s_backend["p99_ms"] / s_bare["p99_ms"],
            "ratio_allocate": s_all["median_ms"] / s_bare["median_ms"],
            "max_torque_deviation": float(np.max(dev))}


def overhead_breakdown(robot=None, states=None, steps=200) -> dict:
    """Median time of the pieces of one allocate(backend="osqp") call (what the shared interface costs).
    The optimality measure (kkt_residual) is timed too, though a result computes it only when read."""
    from allocator.backends import backend_spec, check_supports
    from allocator.feasibility import kkt_residual, polish
    from allocator.interface import build_problem, make_options
    robot, states = _paper(robot, states)
    idx = np.linspace(0, len(states) - 1, min(steps, len(states))).astype(int)
    solver = backend_spec("osqp").create()
    parts = {k: [] for k in ("make_options+backend_spec+check_supports", "build_problem", "backend.solve",
                             "polish", "objective", "exact_power", "kkt_residual (lazy, on read)")}
    for k in idx:
        t0 = perf()
        opts = make_options()
        spec = backend_spec("osqp")
        check_supports(spec, "energy", opts.delta)
        t1 = perf()
        p = build_problem(robot, states.steering[k], states.wrench[k], states.joint_velocity[k], "energy", options=opts)
        t2 = perf()
        sol = solver.solve(p)
        t3 = perf()
        tau, _ = polish(p.C, p.wrench, p.lower, p.upper, sol.torques)
        t4 = perf()
        float(p.criterion.values(tau).sum())
        t5 = perf()
        p.criterion.exact_power(tau)
        t6 = perf()
        kkt_residual(p.criterion, p.C, p.lower, p.upper, tau)
        t7 = perf()
        for key, dt in zip(parts, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, t6 - t5, t7 - t6)):
            parts[key].append(dt)
    return {k: float(np.median(v) * 1e3) for k, v in parts.items()}


def speed_report(robot=None, states=None, steps=300, criteria=("energy", "feasible_zone")) -> str:
    """Markdown: per-call median/p99 per backend and criterion, the osqp overhead ratio and its breakdown."""
    import platform
    robot, states = _paper(robot, states)
    lines = [f"Paper trajectory ({steps} steps spread over the {len(states)}, warm: one robot, backend instances "
             f"persist), allocate() wall time per call, first call excluded. Machine: {platform.machine()}, "
             f"Python {platform.python_version()}, shared 2-core host (numbers are noisy).", ""]
    lat = {c: backend_latency(robot, states, None, c, steps) for c in criteria}
    names = sorted(set().union(*[set(v) for v in lat.values()]))
    lines.append("| backend | " + " | ".join(f"{c} median ms | {c} p99 ms" for c in criteria) + " |")
    lines.append("|---|" + "---:|---:|" * len(criteria))
    for n in names:
        cells = []
        for c in criteria:
            s = lat[c].get(n)
            cells += (["-", "-"] if s is None else [s.get("error", "")[:40], ""] if "error" in s
                      else [f"{s['median_ms']:.3f}", f"{s['p99_ms']:.3f}"])
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    ov = osqp_overhead(robot, states, steps)
    lines += ["", f"osqp overhead ({ov['steps']} steps, {ov['method']}): our backend's call median "
              f"{ov['ours']['median_ms']:.3f} ms (p99 {ov['ours']['p99_ms']:.3f}), "
              f"bare {ov['bare']['median_ms']:.3f} ms "
              f"(p99 {ov['bare']['p99_ms']:.3f}): **ratio {ov['ratio']:.2f}x** (p99 {ov['ratio_p99']:.2f}x); "
              f"allocate() end to end {ov['allocate']['median_ms']:.3f} ms: {ov['ratio_allocate']:.2f}x; "
              f"max |tau_ours - tau_bare| = {ov['max_torque_deviation']:.1e} N m.", ""]
    br = overhead_breakdown(robot, states)
    lines.append("Where one allocate(backend='osqp') call spends its time (medians, ms): " +
                 ", ".join(f"{k} {v:.3f}" for k, v in br.items()) + ".")
    return "\n".join(lines)


def write_speed_into_docs(text: str, path="docs/solvers.md") -> bool:
    from .docblocks import write_block
    return write_block(path, "<!-- speed-report:begin -->", "<!-- speed-report:end -->", text)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--docs", default=None, help="write the speed report into this file (docs/solvers.md)")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--backends", default=None)
    ap.add_argument("--criterion", default="energy")
    ap.add_argument("--profile", action="store_true", help="pyinstrument profile of 300 allocate(osqp) calls")
    args = ap.parse_args(argv)
    robot, states = _paper()
    if args.docs:
        text = speed_report(robot, states, args.steps)
        print(text)
        write_speed_into_docs(text, args.docs)
        return 0
    backends = None if not args.backends else args.backends.split(",")
    lat = backend_latency(robot, states, backends, args.criterion, args.steps)
    print(f"per-call allocate() time on the paper trajectory ({args.criterion}, {args.steps} steps):")
    print("| backend | median ms | p99 ms |")
    print("|---|---:|---:|")
    for name, s in lat.items():
        if "error" in s:
            print(f"| {name} | error: {s['error']} | |")
        else:
            print(f"| {name} | {s['median_ms']:.3f} | {s['p99_ms']:.3f} |")
    ov = osqp_overhead(robot, states, args.steps)
    print(f"\nosqp overhead: our backend's call median {ov['ours']['median_ms']:.3f} ms, bare "
          f"{ov['bare']['median_ms']:.3f} ms, ratio {ov['ratio']:.2f}x (p99 ratio {ov['ratio_p99']:.2f}x); allocate() "
          f"{ov['allocate']['median_ms']:.3f} ms, {ov['ratio_allocate']:.2f}x; "
          f"max |dtau| {ov['max_torque_deviation']:.1e}")
    print("breakdown (median ms):", {k: round(v, 4) for k, v in overhead_breakdown(robot, states).items()})
    if args.profile:
        from pyinstrument import Profiler

        from allocator.interface import allocate
        prof = Profiler(interval=0.0001)
        prof.start()
        for k in range(0, len(states), max(1, len(states) // 300)):
            allocate(robot, states.steering[k], states.wrench[k], states.joint_velocity[k], backend="osqp")
        prof.stop()
        print(prof.output_text(unicode=False, color=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
