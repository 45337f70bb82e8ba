"""allocate(): the one allocation interface (SPEC section 7). Builds the problem once, hands it to a
backend, and applies the checks every backend shares (limits, wrench residual, optimality, saturation)."""

from __future__ import annotations

import math
import time
from dataclasses import fields
from functools import partial

import numpy as np

from .backends import BackendFailure, TimeLimitReached, backend_spec, check_supports
from .criteria import CRITERIA, DEFAULT_ZONE_WEIGHT, Criterion
from .energy import DEFAULT_SMOOTHING
from .feasibility import closest_wrench, kkt_residual, polish
from .kinematics import constraint_matrix
from .problem import AllocationProblem, AllocationResult, Options
from .robot import Robot, load_robot
from .validation import AllocationInputError, finite_vector as _vector

OPTION_NAMES = tuple(f.name for f in fields(Options))
DEFAULT_OPTIONS = Options()  # immutable (frozen, every field a number, string or tuple): shared by calls without options
START_NAMES = ("auto", "all_ones", "pseudo_inverse", "warm_start")
FEASIBILITY_TOL = 1e-9  # wrench residual under which a problem counts as met (relative to 1 + |F|)


def make_options(**options) -> Options:
    """Options from keyword arguments; unknown names and bad values raise errors naming them."""
    if not options:
        return DEFAULT_OPTIONS
    unknown = set(options) - set(OPTION_NAMES)
    if unknown:
        raise AllocationInputError(f"options.{sorted(unknown)[0]}", f"unknown option; options: {list(OPTION_NAMES)}")
    o = {k: v for k, v in options.items() if v is not None}
    for key in ("delta", "tolerance", "time_limit", "zone_weight"):
        if key in o:
            v = o[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise AllocationInputError(f"options.{key}", f"must be a finite number, got {v!r}")
            if v < 0 or (v == 0 and key != "delta"):
                raise AllocationInputError(f"options.{key}", f"must be {'>= 0' if key == 'delta' else '> 0'}, got {v}")
            o[key] = float(v)
    if "max_iterations" in o:
        v = o["max_iterations"]
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise AllocationInputError("options.max_iterations", f"must be a positive integer, got {v!r}")
    if "start" in o and o["start"] not in START_NAMES:
        raise AllocationInputError("options.start", f"unknown start {o['start']!r}; starts: {list(START_NAMES)}")
    if "weights" in o:
        o["weights"] = tuple(float(w) for w in o["weights"])
    return Options(**o)


def build_problem(robot: Robot, steering, wrench, joint_velocity=None, criterion="energy", *, twist=None,
                  limits=None, warm_start=None, options: Options | None = None) -> AllocationProblem:
    """The allocation problem for one control step (built once per call, handed to any backend)."""
    options = options or DEFAULT_OPTIONS
    if criterion not in CRITERIA:
        raise AllocationInputError("criterion", f"unknown {criterion!r}; criteria: {sorted(CRITERIA)}")
    phi = _vector(steering, robot.n, "steering")
    F = _vector(wrench, 3, "wrench")
    C = constraint_matrix(robot.x, robot.y, robot.radius, robot.offset, phi)  # phi checked above
    if joint_velocity is not None and twist is not None:
        raise AllocationInputError("joint_velocity", "give joint_velocity or twist, not both")
    if joint_velocity is not None:
        qd = _vector(joint_velocity, robot.m, "joint_velocity")
    elif twist is not None:
        qd = C @ _vector(twist, 3, "twist")
    else:
        qd = None
    qdz = np.zeros(robot.m) if qd is None else qd
    if limits is not None:
        lower = _vector(limits[0], robot.m, "limits.lower")
        upper = _vector(limits[1], robot.m, "limits.upper")
        if np.any(lower >= upper):
            raise AllocationInputError("limits", "every lower limit must be below its upper limit")
    else:
        lower, upper = robot.torque_limits(qd)
    if qd is not None and robot.has_friction:
        # Eq. 8: the motors also supply joint friction; C^T (tau - tau_f) = F  <=>  C^T tau = F + C^T tau_f
        F = F + C.T @ robot.joint_friction(qd)
    if options.weights is not None:
        weights = _vector(options.weights, robot.m, "options.weights")
        if np.any(weights <= 0):
            raise AllocationInputError("options.weights", "weights must be > 0")
    else:
        weights = None
    crit = Criterion(criterion, lower, upper, qdz, robot.kappa_a, robot.kappa_b,
                     delta=options.delta, weights=weights,
                     zone_weight=options.zone_weight if options.zone_weight is not None else DEFAULT_ZONE_WEIGHT)
    ws = None if warm_start is None else _vector(warm_start, robot.m, "warm_start")
    return AllocationProblem(C, F, lower, upper, qdz, crit, options, ws, scaling=robot.lever,
                             structure_key=(robot.m, criterion, options.delta > 0, qd is not None))


def allocate(robot, steering=None, wrench=None, joint_velocity=None, criterion="energy", backend="osqp", *,
             twist=None, limits=None, warm_start=None, **options) -> AllocationResult:
    """Joint torques meeting the wrench within the limits at least criterion cost (SPEC sections 4 and 7).

    robot: a Robot, a preset name or an inline description. steering: n angles (rad). wrench: (f_x, f_y,
    m_z). joint_velocity (2n) or twist (3): optional, feeds [tau qdot]+ and the reported power. limits:
    optional (lower, upper) override. warm_start: a previous torque vector. options: delta, tolerance,
    max_iterations, time_limit, weights, zone_weight, start, solver.
    """
    robot = load_robot(robot)
    opts = make_options(**options)
    spec = backend_spec(backend)
    check_supports(spec, criterion, opts.delta)
    problem = build_problem(robot, steering, wrench, joint_velocity, criterion, twist=twist, limits=limits,
                            warm_start=warm_start, options=opts)
    solver = robot.workspace(("backend", spec.name), spec.create)
    return solve_with(solver, spec.name, problem, has_velocity=joint_velocity is not None or twist is not None)


def solve_with(solver, name: str, problem: AllocationProblem, has_velocity: bool = True) -> AllocationResult:
    """Run one backend on a built problem and apply the shared checks."""
    t0 = time.perf_counter()
    with getattr(solver, "lock", _NO_LOCK):
        sol = solver.solve(problem)
    elapsed = (time.perf_counter() - t0) * 1e3
    C, F, lo, up = problem.C, problem.wrench, problem.lower, problem.upper
    crit = problem.criterion
    unallocated = None
    if sol.status == "infeasible":
        tau, unallocated = closest_wrench(C, F, lo, up)
        if np.max(np.abs(unallocated)) <= 1e-6 * (1.0 + np.max(np.abs(F))):
            # the wrench is met, but only on the boundary of the box (no strictly feasible point)
            unallocated = np.zeros(3) if crit.barrier else None
        status = "saturated" if unallocated is not None else "optimal"
        if unallocated is None:
            tau, r = polish(C, F, lo, up, tau)
        else:
            r = F - C.T @ tau
    elif sol.status in ("optimal", "max_iterations"):
        if sol.torques is None or np.shape(sol.torques) != lo.shape or not np.isfinite(sol.torques).all():
            raise BackendFailure(name, "returned no finite torque vector of the right length")
        tau, r = polish(C, F, lo, up, sol.torques)  # within the limits, r = F - C^T tau
        status = "optimal"
    elif sol.status == "time_limit":
        raise TimeLimitReached(name, sol.message or "time limit reached")
    else:
        raise BackendFailure(name, sol.message or sol.status)
    # both branches return torques within the limits (polish and closest_wrench clip): never outside them
    residual = float(np.abs(r).max())
    if status == "optimal" and residual > 1e-6 * (1.0 + float(np.abs(F).max())):
        raise BackendFailure(name, f"returned torques that miss the wrench by {residual:.3g}")
    objective = float(crit.values(tau).sum())
    # the optimality measure is computed on first access (AllocationResult.optimality): a control loop that
    # does not read it does not pay for the gradient and the multiplier fit
    optimality = partial(kkt_residual, crit, C, lo, up, tau) if status == "optimal" else None
    power = crit.exact_power(tau) if has_velocity else None
    message = sol.message
    if sol.status == "max_iterations":
        message = (message + "; " if message else "") + "iteration cap reached"
    return AllocationResult(tau, status, objective, crit.name, name, sol.iterations, residual, elapsed,
                            unallocated, power, message, converged=sol.status != "max_iterations",
                            optimality_measure=optimality)


class _NoLock:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


_NO_LOCK = _NoLock()
