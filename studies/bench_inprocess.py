"""The in-process section of `pcw-allocator bench`: `Allocator.step` along the paper trajectory.

- latency: every selected backend x criterion, one `Allocator` each, stepped along the trajectory (each
  step warm-started from the previous one, as a control loop runs it); median and p99 per step.
- the targets of issues 11 and 29 measured in process, each side by side with its reference in one loop:
  `step_vs_bare_daqp`, `step_vs_cvxpygen`, `batch_allocations_per_s`, `naive_cvxpy_speedup`, `osqp_overhead`,
  `step_p99_newton_ms`, `step_p99_dual_ms`.
- `newton` against `gpm`: time, iterations, and how far apart the two optima are.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence

import numpy as np

from allocator import (
    CRITERIA,
    Allocator,
    AllocatorError,
    allocate,
    backend_specs,
    installed_backends,
    load_robot,
)
from allocator.interface import run as run_step
from allocator.trajectory import trajectory_states
from solvers.qp import accept

from .benchtools import (
    not_measured,
    perf,
    ratio,
    ratio_target,
    side_by_side,
    summarize,
    target,
)

PAPER_ROBOT = "paper-4pcw"
CRITERIA_ORDER = ("energy", "min_norm", "feasible_zone", "energy_zone", "paper")


class Paper:
    """The paper robot and its states along the trajectory of Eq. 41 (1257 steps of 0.1 s)."""

    def __init__(self) -> None:
        self.robot = load_robot(PAPER_ROBOT)
        self.states = trajectory_states(self.robot)

    def __len__(self) -> int:
        return len(self.states)

    def state(self, k: int) -> dict:
        s = self.states
        return {"steering": s.steering[k], "wrench": s.wrench[k], "joint_velocity": s.joint_velocity[k]}


# --- which backends and criteria --------------------------------------------------------------------------
def pairs(backends: Sequence[str] | None, criteria: Sequence[str] | None) -> list[tuple[str, str]]:
    """(backend, criterion) pairs of the latency table: the selected (default: every installed) backends
    with every selected criterion each solves."""
    installed = installed_backends()
    names = list(backends) if backends else installed
    missing = [b for b in names if b not in installed]
    if missing:
        raise ValueError(f"--backends: {missing[0]!r} is not installed here; installed: {installed}")
    crits = list(criteria) if criteria else list(CRITERIA_ORDER)
    unknown = [c for c in crits if c not in CRITERIA]
    if unknown:
        raise ValueError(f"--criteria: unknown {unknown[0]!r}; criteria: {sorted(CRITERIA)}")
    specs = backend_specs(include_missing=False)
    return [(b, c) for b in names for c in crits if c in specs[b].criteria]


# --- latency: one Allocator stepped along the states ------------------------------------------------------
def step_latency(robot, states, backend: str, criterion: str, items: Sequence[int], budget: float,
                 keep: bool = False) -> dict:
    """`Allocator(robot, criterion, backend).step` over the items of `states`, in order, until `budget`
    seconds have passed. The build and the first step (solver set-up, imports, compilation) are timed
    apart and not counted. With keep, also {step: (objective, seconds, iterations, torques)}."""
    row = {"backend": backend, "criterion": criterion}
    kept: dict = {}
    t0 = perf()
    try:
        alloc = Allocator(robot, criterion, backend)
    except AllocatorError as exc:
        return {**row, **summarize([]), "solve_median_ms": None, "iterations_mean": None, "iterations_max": None,
                "statuses": {}, "errors": 1, "first_error": f"{type(exc).__name__}: {exc}"}
    row["build_ms"] = (perf() - t0) * 1e3
    s = states
    times, solve_ms, iters, statuses, errors = [], [], [], {}, []
    start = perf()
    for j, k in enumerate(items):
        t0 = perf()
        try:
            res = alloc.step(s.steering[k], s.wrench[k], s.joint_velocity[k])
        except AllocatorError as exc:  # a solver's failure on a valid problem: counted, the run goes on
            errors.append(f"step {k}: {type(exc).__name__}: {exc}")
            continue
        dt = perf() - t0
        if j == 0:
            row["first_step_ms"] = dt * 1e3
            start = perf()  # the budget counts the timed steps (a first step that compiles or loads is apart)
            continue
        times.append(dt)
        solve_ms.append(res.solve_time_ms)
        if res.iterations is not None:
            iters.append(res.iterations)
        statuses[res.status] = statuses.get(res.status, 0) + 1
        if keep:
            kept[k] = (res.objective, dt, res.iterations, res.torques)
        if perf() - start > budget:
            break
    row.update(summarize(times))
    row.update({"solve_median_ms": float(np.median(solve_ms)) if solve_ms else None,
                "iterations_mean": float(np.mean(iters)) if iters else None,
                "iterations_max": int(np.max(iters)) if iters else None,
                "statuses": statuses, "errors": len(errors), "first_error": errors[0] if errors else None})
    if keep:
        row["_kept"] = kept
    return row


def newton_vs_gpm(rows: list[dict]) -> dict:
    """Per criterion both ran: time and iteration ratios on the common steps, and the optima's distance."""
    by = {(r["backend"], r["criterion"]): r.get("_kept") for r in rows}
    out = {}
    for (backend, criterion), g in by.items():
        nw = by.get(("newton", criterion))
        if backend != "gpm" or not g or not nw:
            continue
        common = sorted(set(g) & set(nw))  # gpm may stop early on its budget
        rel = [abs(g[k][0] - nw[k][0]) / max(1.0, abs(nw[k][0])) for k in common]
        g_ms = float(np.median([g[k][1] for k in common])) * 1e3
        n_ms = float(np.median([nw[k][1] for k in common])) * 1e3
        g_it = [g[k][2] for k in common if g[k][2] is not None]
        n_it = [nw[k][2] for k in common if nw[k][2] is not None]
        out[criterion] = {
            "steps_compared": len(common), "gpm_median_ms": g_ms, "newton_median_ms": n_ms,
            "time_ratio_gpm_over_newton": ratio(g_ms, n_ms),
            "gpm_iterations_mean": float(np.mean(g_it)) if g_it else None,
            "newton_iterations_mean": float(np.mean(n_it)) if n_it else None,
            "iteration_ratio_gpm_over_newton": ratio(np.mean(g_it), np.mean(n_it)) if g_it and n_it else None,
            "max_relative_objective_difference": max(rel) if rel else None,
            "max_torque_difference": max(float(np.abs(g[k][3] - nw[k][3]).max()) for k in common)}
    return out


# --- step_vs_bare_daqp -------------------------------------------------------------------------------------
def step_vs_bare_daqp(paper: Paper, steps: int) -> dict:
    """`Allocator.step` (dual, energy) against a bare daqp.Model doing update(H, f, A, bounds) + solve() on the
    lifted QP of the same problems (solvers.daqp_'s form of solvers.qp's layout), side by side, step by step,
    alternating which runs first. The bare side's data is built for every step before the timing; it is set
    up once (on step 0) with solvers.daqp_'s SETTINGS and warm-starts from its own working set."""
    import daqp

    from solvers.daqp_ import SETTINGS, _Form
    from solvers.qp import layout_for

    robot, items = paper.robot, list(range(min(steps, len(paper))))
    builder = Allocator(robot, "energy", "daqp")  # builds the problems; never solves
    problems = [builder.problem(**paper.state(k)) for k in items]
    form = _Form(layout_for(problems[0]))
    data = [form.data(p) for p in problems]  # (Px, f, A, bupper, blower), outside the timing
    Px, f, A, bu, bl = data[0]
    bare = daqp.Model()
    bare.settings = dict(SETTINGS)
    bare.setup(form.H(Px), f, A, bu, bl, form.sense.copy())
    H = [form.H(d[0]) for d in data]
    ours = Allocator(robot, "energy", "dual")
    tau_ours, tau_bare = {}, {}

    def step_ours(k):
        tau_ours[k] = ours.step(**paper.state(k)).torques

    def step_bare(k):
        _, f, A, bu, bl = data[k]
        bare.update(H=H[k], f=f, A=A, bupper=bu, blower=bl)
        tau_bare[k] = bare.solve()[0][:robot.m]

    step_ours(0)  # first use of both: not timed
    bare.solve()
    t = side_by_side({"ours": step_ours, "bare": step_bare}, items[1:])
    o, b = summarize(t["ours"]), summarize(t["bare"])
    dev = max(float(np.abs(tau_ours[k] - tau_bare[k]).max()) for k in items[1:])
    return ratio_target(
        "step_vs_bare_daqp", "Allocator.step (dual, energy) / bare DAQP update + solve on the lifted QP, median",
        ours=("Allocator.step (dual)", o), reference=("bare daqp update+solve", b),
        method="Paper trajectory; one Allocator(robot, 'energy', 'dual') stepped warm against one bare daqp.Model "
               "(solvers.daqp_.SETTINGS) set up once and warm-started from its working set; the bare side's H, "
               "f, A and bounds are solvers.daqp_'s form of solvers.qp's lifted layout for the same problems, "
               "built before the timing and all handed to update() at every step; the two alternate which "
               "runs first at every step",
        steps=len(items) - 1, max_torque_deviation=dev)


# --- step_vs_cvxpygen --------------------------------------------------------------------------------------
def step_vs_cvxpygen(paper: Paper, steps: int, build: bool = True) -> dict:
    """`Allocator.step` (dual, energy) against cvxpygen's generated solver for the same energy QP, its module
    called directly (parameters set, solve), side by side; reported as not measured where cvxpygen is not
    installed or its code does not build here (or, build False, in a --quick run: generating and compiling
    the code takes minutes)."""
    desc = "Allocator.step (dual, energy) / cvxpygen's generated solver called directly, median"
    if not build:
        return not_measured("step_vs_cvxpygen", "not built in a --quick run (code generation and compilation "
                            "take minutes)", desc)
    import importlib.util

    from allocator.extras import missing_message
    if importlib.util.find_spec("cvxpygen") is None:
        return not_measured("step_vs_cvxpygen", missing_message("cvxpygen", "step_vs_cvxpygen"), desc)
    try:
        solve = cvxpygen_solver(paper.robot)
    except Exception as exc:  # noqa: BLE001 - optional: any failure to generate or build is reported
        return not_measured("step_vs_cvxpygen", f"cvxpygen could not be built here: {type(exc).__name__}: "
                            f"{str(exc)[:300]}", desc)
    robot, items = paper.robot, list(range(min(steps, len(paper))))
    ours = Allocator(robot, "energy", "dual", delta=0.0)
    tau_ours, tau_gen = {}, {}

    def step_ours(k):
        tau_ours[k] = ours.step(**paper.state(k)).torques

    def step_gen(k):
        tau_gen[k] = solve(**paper.state(k))

    step_ours(0)
    step_gen(0)
    t = side_by_side({"ours": step_ours, "gen": step_gen}, items[1:])
    o, g = summarize(t["ours"]), summarize(t["gen"])
    dev = max(float(np.abs(tau_ours[k] - tau_gen[k]).max()) for k in items[1:] if tau_gen[k] is not None)
    return ratio_target(
        "step_vs_cvxpygen", desc, ours=("Allocator.step (dual)", o), reference=("cvxpygen generated solver", g),
        method="Paper trajectory; the exact energy QP (delta = 0; tau and t >= |tau|, C^T tau = F, the box) "
               "written in cvxpy with C^T, F, the bounds and the per-joint coefficients as Parameters, "
               "generated by cvxpygen (OSQP, eps_abs = eps_rel = 1e-6) into a temporary folder and compiled; its "
               "Python module called directly (parameter values set, solve) against Allocator.step of the dual "
               "backend at delta = 0, alternating",
        steps=len(items) - 1, max_torque_deviation=dev)


CVXPYGEN_SETTINGS = {"eps_abs": 1e-6, "eps_rel": 1e-6}  # (the generated OSQP has no polishing setting)


def cvxpygen_solver(robot):
    """A function (steering, wrench, joint_velocity) -> torques of cvxpygen's generated OSQP code for the exact
    energy QP (delta = 0), whose C and data it computes per step as a user would."""
    import contextlib
    import importlib
    import io
    import os
    import sys
    import tempfile

    import cvxpy as cp
    from cvxpygen import cpg

    m = robot.m
    CT = cp.Parameter((3, m), name="CT")
    F = cp.Parameter(3, name="F")
    lo, up = cp.Parameter(m, name="lo"), cp.Parameter(m, name="up")
    cc = cp.Parameter(m, name="c", nonneg=True)
    lin = cp.Parameter(m, name="lin")
    tau, t = cp.Variable(m, name="tau"), cp.Variable(m, name="t")
    # the exact energy (delta = 0), docs/spec.md section 4: kappa_b tau^2 + c |tau| + (qd / 2) tau,
    # c = kappa_a + |qd| / 2, with t >= |tau| (the lifting of solvers.qp); DPP: the parameters multiply
    # variables linearly
    objective = cp.sum(cp.multiply(robot.kappa_b, cp.square(tau))) + cc @ t + lin @ tau
    cons = [CT @ tau == F, tau >= lo, tau <= up, t >= tau, t >= -tau]
    problem = cp.Problem(cp.Minimize(objective), cons)
    parent = tempfile.mkdtemp(prefix="bench-cvxpygen-")
    cwd = os.getcwd()
    sys.path.insert(0, parent)  # cvxpygen imports the generated package by its (relative) folder name
    try:
        os.chdir(parent)
        with contextlib.redirect_stdout(io.StringIO()):
            cpg.generate_code(problem, code_dir="pcw_cpg", solver="OSQP", wrapper=True, prefix="pcw")
    finally:
        os.chdir(cwd)
    module = importlib.import_module("pcw_cpg.cpg_module")  # (imported once by cvxpygen's registration)
    for name, value in CVXPYGEN_SETTINGS.items():
        getattr(module, f"set_solver_{name}")(value)
    names = ("CT", "F", "lo", "up", "c", "lin")

    def solve(steering, wrench, joint_velocity):  # the generated module called directly, as cpg_solve does
        C = robot.constraint_matrix(steering)
        lower, upper = robot.torque_limits(joint_velocity)
        values = (C.T, wrench, lower, upper, robot.kappa_a + np.abs(joint_velocity) / 2, joint_velocity / 2)
        updated, params = module.pcw_cpg_updated(), module.pcw_cpg_params()
        for name, value in zip(names, values):
            setattr(updated, name, True)
            setattr(params, name, list(np.asarray(value, dtype=float).flatten(order="F")))
        result = module.solve(updated, params)
        return np.array(result.cpg_prim.tau)

    solve.module = module
    return solve


# --- osqp_overhead ----------------------------------------------------------------------------------------
def osqp_overhead(paper: Paper, steps: int) -> dict:
    """One-shot `allocate()` (osqp, energy) against a bare one-shot OSQP (new solver, setup, solve) on the
    same matrices, step by step, alternating which runs first; neither is warm-started."""
    import osqp

    from solvers.osqp_ import SETTINGS
    from solvers.qp import layout_for

    robot, items = paper.robot, list(range(min(steps, len(paper))))
    builder = Allocator(robot, "energy", "osqp")
    problems = [builder.problem(**paper.state(k)) for k in items]
    layout = layout_for(problems[0])
    data = []
    for p in problems:  # the CSC matrices too: built before the timing
        Px, q, Ax, lo, up = layout.fill(p)
        data.append((layout.P_matrix(Px), q, layout.A_matrix(Ax), lo, up))
    tau_ours, tau_bare = {}, {}

    def one_shot_ours(k):
        tau_ours[k] = allocate(robot, criterion="energy", backend="osqp", **paper.state(k)).torques

    def one_shot_bare(k):
        solver = osqp.OSQP()
        solver.setup(*data[k], **SETTINGS)
        tau_bare[k] = solver.solve(raise_error=False).x[:robot.m]

    one_shot_ours(0)  # imports and first-use costs: not timed
    one_shot_bare(0)
    t = side_by_side({"ours": one_shot_ours, "bare": one_shot_bare}, items[1:])
    o, b = summarize(t["ours"]), summarize(t["bare"])
    dev = max(float(np.abs(tau_ours[k] - tau_bare[k]).max()) for k in items[1:])
    return ratio_target(
        "osqp_overhead", "one-shot allocate() (osqp, energy) / bare one-shot OSQP, median",
        ours=("allocate()", o), reference=("bare osqp.OSQP() + setup + solve", b),
        method="Bare = what a user calling OSQP once per problem does: osqp.OSQP(), setup(P, q, A, l, u, "
               "**solvers.osqp_.SETTINGS), solve(), on the matrices our allocate() solves (solvers.qp's layout, "
               "P and A as CSC, built before the timing, so the bare side does not pay for building them); "
               "ours = allocate(robot, steering, wrench, joint_velocity, backend='osqp') from the robot state "
               "(validation, C, Eq. 33 limits, the problem, OSQP set-up and solve, polish; the objective and "
               "the power are evaluated when read, and neither side reads them); "
               "neither warm-started; the two alternate which runs first at every step",
        steps=len(items) - 1, max_torque_deviation=dev)


# --- naive_cvxpy_speedup ----------------------------------------------------------------------------------
def naive_cvxpy_step(robot, steering, wrench, joint_velocity):
    """What a user writes without this project: the exact energy problem built and solved from scratch."""
    import cvxpy as cp
    C = robot.constraint_matrix(steering)
    lo, up = robot.torque_limits(joint_velocity)
    tau = cp.Variable(robot.m)
    power = cp.sum(cp.multiply(robot.kappa_b, cp.square(tau)) + cp.multiply(robot.kappa_a, cp.abs(tau))
                   + cp.pos(cp.multiply(joint_velocity, tau)))
    problem = cp.Problem(cp.Minimize(power), [C.T @ tau == wrench, tau >= lo, tau <= up])
    with warnings.catch_warnings():  # cvxpy's default solver sometimes says "may be inaccurate"
        warnings.simplefilter("ignore", UserWarning)
        problem.solve()
    return tau.value, problem.solver_stats.solver_name


NAIVE_BLOCK = 10


NAIVE_CONTENDERS = ("dual", "daqp", "osqp")  # our fastest energy backends (daqp where it is installed)


def naive_cvxpy(paper: Paper, steps: int, backends: Sequence[str] | None = None) -> dict:
    """cvxpy rebuilt per step against `Allocator.step` of each backend (energy), on the same steps, in
    blocks of NAIVE_BLOCK steps per contender, the order rotating from block to block. Our side runs warm
    inside its block as in a control loop (a cvxpy call between two of ours would evict ours from the
    caches). The target compares with the fastest of `backends` (default: NAIVE_CONTENDERS installed here)."""
    if backends is None:
        backends = [b for b in NAIVE_CONTENDERS if b in installed_backends()]
    robot, items = paper.robot, list(range(min(steps, len(paper))))
    allocators = {b: Allocator(robot, "energy", b) for b in backends}
    tau: dict[str, dict] = {name: {} for name in ("cvxpy", *backends)}
    solver = []

    def naive(k):
        tau["cvxpy"][k], name = naive_cvxpy_step(robot, **paper.state(k))
        solver.append(name)

    def ours(b):
        def fn(k):
            tau[b][k] = allocators[b].step(**paper.state(k)).torques
        return fn

    calls = {"cvxpy": naive, **{b: ours(b) for b in backends}}
    for fn in calls.values():  # imports, first compilation, solver set-up: not timed
        fn(items[0])
    t = side_by_side(calls, items[1:], block=NAIVE_BLOCK)
    s = {name: summarize(v) for name, v in t.items()}
    fastest = min(backends, key=lambda b: s[b]["median_ms"])
    per_backend = {}
    for b in backends:
        dev = [float(np.abs(tau["cvxpy"][k] - tau[b][k]).max()) for k in items[1:] if tau["cvxpy"][k] is not None]
        per_backend[b] = {**s[b], "speedup": ratio(s["cvxpy"]["median_ms"], s[b]["median_ms"]),
                          "max_torque_deviation": max(dev) if dev else None}
    return ratio_target(
        "naive_cvxpy_speedup",
        "cvxpy rebuilt per step / the fastest energy backend's Allocator.step, median",
        ours=(f"Allocator.step ({fastest})", s[fastest]), reference=("cvxpy rebuilt per step", s["cvxpy"]),
        method=f"Paper trajectory; a cvxpy Problem with the exact energy (cp.abs, cp.pos) built and solved at "
               f"every step with cvxpy's default solver ({solver[-1] if solver else '?'}), against warm "
               f"Allocator.step of {', '.join(backends)} (smoothed energy, delta = 0.01 N m) on the same steps, "
               f"in blocks of {NAIVE_BLOCK} steps per contender, the order rotating from block to block",
        steps=len(items) - 1, fastest=fastest, backends=per_backend)


# --- batch_allocations_per_s ------------------------------------------------------------------------------
BATCH_REPEATS = 7


def batch_allocations(paper: Paper, steps: int) -> dict:
    """Allocator.step_batch (dual, energy) on the trajectory's states as one batch, on one core: allocations
    per second (median and the slowest of BATCH_REPEATS batches), beside one Allocator.step per state after a
    reset (the same independent states one by one), alternating."""
    import os

    robot, items = paper.robot, list(range(min(steps, len(paper))))
    s = paper.states
    phi, F, qd = s.steering[items], s.wrench[items], s.joint_velocity[items]
    alloc = Allocator(robot, "energy", "dual")
    single = Allocator(robot, "energy", "dual")
    alloc.step_batch(phi[:5], F[:5], qd[:5])  # first use: not timed
    batch_t, single_t = [], []
    last = None
    for rep in range(BATCH_REPEATS):
        for name in (("batch", "single") if rep % 2 == 0 else ("single", "batch")):
            t0 = perf()
            if name == "batch":
                last = alloc.step_batch(phi, F, qd)
                batch_t.append((perf() - t0) / len(items))
            else:
                for k in items[: max(len(items) // 10, 1)]:
                    single.reset()
                    single.step(phi[k], F[k], qd[k])
                single_t.append((perf() - t0) / max(len(items) // 10, 1))
    per_s = 1.0 / float(np.median(batch_t))
    slowest = 1.0 / float(np.max(batch_t))
    return target("batch_allocations_per_s", per_s, "Allocator.step_batch (dual, energy) allocations per second, "
                  "one core, paper robot", ours=("step_batch", summarize(batch_t)),
                  reference=("Allocator.step per state", summarize(single_t)),
                  method=f"The paper trajectory's {len(items)} states as one step_batch call (independent states, "
                         f"each from a cold start), {BATCH_REPEATS} repeats alternating with one Allocator.step "
                         f"per state (reset before each) on a tenth of them; one process, the kernel single-threaded "
                         f"(affinity {len(os.sched_getaffinity(0))} CPUs)",
                  states=len(items), slowest_batch_per_s=slowest, one_by_one_per_s=1.0 / float(np.median(single_t)),
                  statuses={str(k): int(v) for k, v in zip(*np.unique(last.status, return_counts=True))})


# --- what every backend's step shares ----------------------------------------------------------------------
class _Answered:
    """A backend that returns torques solved beforehand (the step's own work without a solve), handed over
    through solvers.qp.accept as the QP backends hand over theirs (its checks, and the residual finish reuses)."""

    name = "answered"

    def __init__(self, torques: list) -> None:
        self.torques, self.k = torques, 0

    def solve(self, problem):
        return accept(problem, self.torques[self.k].copy(), self.name, iterations=1)

    def reset(self) -> None:
        pass


def shared_path(paper: Paper, steps: int) -> dict:
    """`Allocator.step` (energy) whose backend hands back osqp's torques for the step, solved beforehand: the
    per-step work every QP backend shares (input checks, C, the problem, fixed joints, accept's checks, polish,
    the result), and osqp's step beside it for the part that is the backend's. A diagnostic, not a target."""
    items = list(range(min(steps, len(paper))))
    osqp_alloc = Allocator(paper.robot, "energy", "osqp")
    answers = [osqp_alloc.step(**paper.state(k)).torques for k in items]
    builder = Allocator(paper.robot, "energy", "osqp")  # builds the step's problem; never solves
    backend = _Answered(answers)

    def shared(k):  # what Allocator.step does (the robot's own limits fix no joint: none_fixed, as it finds)
        backend.k = k
        run_step(backend, backend.name, builder.problem(**paper.state(k)), none_fixed=True)

    shared(items[0])

    def whole(k):
        osqp_alloc.step(**paper.state(k))

    t = side_by_side({"shared": shared, "osqp": whole}, items[1:])
    s, o = summarize(t["shared"]), summarize(t["osqp"])
    return {"steps": len(items) - 1, "shared": s, "osqp_step": o, "shared_fraction_p50": ratio(s["median_ms"],
                                                                                               o["median_ms"]),
            "method": "Allocator(paper, 'energy', 'osqp') whose backend returns the torques osqp found for the "
                      "same step (solved beforehand), against a real osqp Allocator, alternating step by step"}


# --- a control loop's idle gap -----------------------------------------------------------------------------
IDLE_GAP_S = 0.001  # a 1 kHz loop's gap between two steps, slept (the CPU idles, as between two ticks)


def idle_gap(paper: Paper, steps: int, backend: str = "osqp") -> dict:
    """`Allocator.step` back to back against the same steps each after the CPU slept IDLE_GAP_S (the idle-state
    cost a real loop pays and a tight loop does not: allocator/realtime.py): one pass along the trajectory
    back to back, then, reset, the same pass with the sleeps (the first step of each not counted). A
    diagnostic, not a target."""
    import time

    items = list(range(min(steps, len(paper))))
    alloc = Allocator(paper.robot, "energy", backend)
    passes: dict[bool, list[float]] = {False: [], True: []}
    for idle in (False, True):
        alloc.reset()
        for j, k in enumerate(items):
            if idle:
                time.sleep(IDLE_GAP_S)
            t0 = perf()
            alloc.step(**paper.state(k))
            if j:
                passes[idle].append(perf() - t0)
    t, a = summarize(passes[False]), summarize(passes[True])
    return {"backend": backend, "gap_s": IDLE_GAP_S, "steps": len(passes[False]) + len(passes[True]),
            "back_to_back": t, "after_idle": a, "ratio_p50": ratio(a["median_ms"], t["median_ms"]),
            "method": f"One Allocator(paper, 'energy', {backend!r}) along the trajectory twice: back to back, "
                      f"then (reset) each step after a time.sleep({IDLE_GAP_S:g}) (the CPU idles); the first "
                      f"step of each pass not counted"}


# --- the section ------------------------------------------------------------------------------------------
def step_p99_targets(rows: list[dict]) -> list[dict]:
    """p99 of Allocator.step for newton and dual (energy), from the latency table."""
    out = []
    for backend in ("newton", "dual"):
        name = f"step_p99_{backend}_ms"
        desc = f"p99 of Allocator.step ({backend}, energy) in ms, paper robot"
        row = next((r for r in rows if r["backend"] == backend and r["criterion"] == "energy"), None)
        if row is None or row["p99_ms"] is None:
            why = "not in this run's latency table (--backends / --criteria)" if row is None else row["first_error"]
            out.append(not_measured(name, why, desc))
            continue
        out.append(target(name, row["p99_ms"], desc,
                          ours=(f"Allocator.step ({backend})", row),
                          method="The latency table's energy row: one Allocator stepped warm along the paper "
                                 "trajectory, alone (first step excluded)", steps=row["n"]))
    return out


def run(cfg, paper: Paper, log) -> dict:
    """The section: latency table, target comparisons, newton against gpm."""
    todo = pairs(cfg.backends, cfg.criteria)
    items = list(range(min(cfg.steps, len(paper))))
    log(f"in process: {len(todo)} backend x criterion pairs, up to {len(items)} steps each "
        f"(budget {cfg.budget:g} s each)")
    rows = []
    for backend, criterion in todo:
        row = step_latency(paper.robot, paper.states, backend, criterion, items, cfg.budget,
                           keep=backend in ("gpm", "newton"))
        rows.append(row)
        log(f"  {backend:>22} {criterion:>13}: median {_ms(row['median_ms'])} ms, p99 {_ms(row['p99_ms'])} ms "
            f"(n={row['n']}{', errors ' + str(row['errors']) if row['errors'] else ''})")
    gpm = newton_vs_gpm(rows)
    for r in rows:
        r.pop("_kept", None)
    targets = []
    for label, fn, steps in (("step_vs_bare_daqp", step_vs_bare_daqp, cfg.compare_steps),
                             ("step_vs_cvxpygen", step_vs_cvxpygen, cfg.compare_steps),
                             ("batch_allocations_per_s", batch_allocations, cfg.steps),
                             ("osqp_overhead", osqp_overhead, cfg.one_shot_steps),
                             ("naive_cvxpy_speedup", naive_cvxpy, cfg.naive_steps)):
        log(f"target {label}: {steps} steps side by side")
        t = fn(paper, steps, not cfg.quick) if fn is step_vs_cvxpygen else fn(paper, steps)
        targets.append(t)
        if t["value"] is None:
            log(f"  not measured: {t.get('not_measured')}")
            continue
        if label == "batch_allocations_per_s":
            log(f"  {t['value']:.0f} allocations/s (goal {t['op']} {t['goal']:g}); one by one "
                f"{t['one_by_one_per_s']:.0f}/s")
            continue
        log(f"  {t['ours']} {_ms(t['ours_median_ms'])} ms [p99 {_ms(t['ours_p99_ms'])}] vs {t['reference']} "
            f"{_ms(t['reference_median_ms'])} ms [p99 {_ms(t['reference_p99_ms'])}]: {t['value']:.3g} "
            f"(goal {t['op']} {t['goal']:g})")
    targets += step_p99_targets(rows)
    shared = shared_path(paper, min(cfg.steps, 600))
    log(f"shared per-step path: {_ms(shared['shared']['median_ms'])} ms of osqp's "
        f"{_ms(shared['osqp_step']['median_ms'])} ms step")
    first = first_use(empty_cache=not cfg.quick)
    for label, t in first.items():
        if "error" not in t:
            log(f"first use ({label}): import {t['import_s']:.2f} s, Allocator {t['allocator_s']:.2f} s, first step "
                f"{t['first_step_s']:.3f} s (CPU {t['cpu_s']:.2f} s in all)")
    gap = idle_gap(paper, min(cfg.steps, 600))
    log(f"idle gap: step {_ms(gap['back_to_back']['median_ms'])} ms back to back, "
        f"{_ms(gap['after_idle']['median_ms'])} ms after {gap['gap_s'] * 1e3:g} ms idle")
    return {"robot": PAPER_ROBOT, "trajectory_steps": len(paper), "steps_requested": len(items),
            "latency": rows, "newton_vs_gpm": gpm, "shared_path": shared, "idle_gap": gap, "first_use": first,
            "targets": targets}


# --- the compiled step's first use --------------------------------------------------------------------------
FIRST_USE = """
import json, time
t0 = time.perf_counter()
import allocator
t1 = time.perf_counter()
alloc = allocator.Allocator("paper-4pcw", "energy", "dual")
t2 = time.perf_counter()
alloc.step([0.1] * 4, [10.0, 0.0, 1.0], [0.5] * 8)
t3 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "allocator_s": t2 - t1, "first_step_s": t3 - t2,
                  "cpu_s": time.process_time()}))
"""


def first_use(empty_cache: bool) -> dict:
    """`import allocator`, the first Allocator (dual) and its first step, each in a fresh interpreter: with numba's
    on-disk cache as it is, with the compiler off (PCW_NO_COMPILE=1: the same functions as Python) and, when
    empty_cache, with an empty cache (NUMBA_CACHE_DIR a new folder: the whole compilation, as on a fresh clone)."""
    import json
    import os
    import subprocess
    import sys
    import tempfile

    runs = {"cached": {}, "python_fallback": {"PCW_NO_COMPILE": "1"}}
    out = {}
    with tempfile.TemporaryDirectory() as empty:
        if empty_cache:
            runs["empty_cache"] = {"NUMBA_CACHE_DIR": empty}
        for label, env in runs.items():
            done = subprocess.run([sys.executable, "-W", "ignore", "-c", FIRST_USE], capture_output=True, text=True,
                                  env={**os.environ, **env}, timeout=900)
            out[label] = json.loads(done.stdout.strip().splitlines()[-1]) if done.returncode == 0 else \
                {"error": done.stderr.strip().splitlines()[-1:] or ["failed"]}
    return out


def _ms(v) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.3f}"
