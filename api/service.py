"""The allocation behind the endpoints: robot look-up, validation against the robot, and the solve.

This runs the same steps as allocator.allocate() (make_options, backend_spec, check_supports,
build_problem, the robot's cached backend, solve_with), split so that every input error is raised, and
named, before any solving starts, and so that whatever goes wrong inside a backend is reported as that
backend's failure. The tests check that the results equal allocate()'s.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import math
import re
from dataclasses import dataclass

import numpy as np

from allocator import (AllocationInputError, BackendFailure, Robot, RobotDescriptionError, TimeLimitReached,
                       UnknownBackendError, UnsupportedCriterionError, backend_specs, build_problem, load_robot,
                       make_options, solve_with)
from allocator.backends import BackendSpec, backend_spec, check_supports, qpsolvers_solver_installed
from allocator.presets import PRESETS

from .errors import BackendError, BackendUnavailable, InputError, TimeLimitError
from .models import AllocateRequest, AllocateResponse, BatchRequest, BatchResponse, State
from .settings import Settings

# allocator's field names -> the request's
_FIELD_MAP = {"steering": "state.steering", "joint_velocity": "state.joint_velocity", "twist": "state.twist"}
_PREFIX = re.compile(r"^([A-Za-z_][\w.\[\]]*): (.*)$", re.S)


def _split(message: str, default_field: str) -> tuple[str, str]:
    m = _PREFIX.match(message)
    return (m.group(1), m.group(2)) if m else (default_field, message)


class RobotCache:
    """Presets built once and shared by every request (a Robot holds per-robot solver caches; each cached
    backend carries its own lock, which allocator.solve_with takes, so no solver serves two threads at once)."""

    def __init__(self):
        self.robots: dict[str, Robot] = {name: load_robot(name) for name in PRESETS}

    def get(self, name: str) -> Robot:
        robot = self.robots.get(name)
        if robot is None:
            raise InputError("robot", f"unknown preset {name!r}; presets: {sorted(self.robots)}")
        return robot


def backend_installed(spec: BackendSpec) -> bool:
    """Usable here: its packages and its module are present (and, for qpsolvers, that solver)."""
    if not spec.installed or importlib.util.find_spec(spec.module) is None:
        return False
    if spec.name.startswith("qpsolvers:"):
        return qpsolvers_solver_installed(spec.name.split(":", 1)[1])
    return True


def installed_backends() -> list[str]:
    return sorted(n for n, s in backend_specs(include_missing=True).items() if backend_installed(s))


@dataclass
class Plan:
    """Everything validated for one request: the robot, the backend's spec, criterion, options."""

    robot: Robot
    spec: BackendSpec
    criterion: str
    options: object
    limits: tuple | None


def resolve_robot(cache: RobotCache, ref) -> Robot:
    if isinstance(ref, str):
        return cache.get(ref)
    try:
        robot = load_robot(ref.model_dump(exclude_none=True))
    except RobotDescriptionError as e:
        f = "robot" if e.field == "robot" else f"robot.{e.field}"
        raise InputError(f, e.message) from None
    derived = np.concatenate([robot.joint_mass, robot.normal_force, [robot.total_mass, robot.platform_inertia],
                              *robot.torque_limits()])
    if not np.all(np.isfinite(derived)):
        raise InputError("robot", "parameters out of range: the derived masses, loads or limits are not finite")
    return robot


def _check_length(values, length, field, what, item=None):
    if values is not None and len(values) != length:
        raise InputError(field, f"must have {length} values ({what}), got {len(values)}", item=item)


def check_state(robot: Robot, state: State, prefix: str = "", item=None) -> None:
    n, m = robot.n, robot.m
    _check_length(state.steering, n, f"{prefix}state.steering", f"one per wheel of robot {robot.name!r}", item)
    _check_length(state.joint_velocity, m, f"{prefix}state.joint_velocity", f"2 per wheel of robot "
                  f"{robot.name!r}", item)
    if state.joint_velocity is not None and state.twist is not None:
        raise InputError(f"{prefix}state.twist", "give state.joint_velocity or state.twist, not both", item=item)


def plan(req: AllocateRequest | BatchRequest, cache: RobotCache, settings: Settings) -> Plan:
    """Validate what a request shares across its steps; raise InputError naming the field."""
    robot = resolve_robot(cache, req.robot)
    m = robot.m
    criterion = req.criterion or settings.default_criterion
    backend = req.backend or settings.default_backend
    opts = {} if req.options is None else req.options.model_dump(exclude_none=True)
    if "weights" in opts:
        _check_length(opts["weights"], m, "options.weights", "one per joint")
    cap = settings.solve_time_limit
    opts["time_limit"] = min(opts.get("time_limit", cap), cap)
    try:
        options = make_options(**opts)
    except AllocationInputError as e:
        raise InputError(e.field, str(e).split(": ", 1)[-1]) from None
    try:
        spec = backend_spec(backend)
    except UnknownBackendError as e:
        raise InputError("backend", _split(str(e), "backend")[1]) from None
    if not backend_installed(spec):
        raise InputError("backend", f"{backend!r} is not installed here; available backends: "
                         f"{installed_backends()}")
    try:
        check_supports(spec, criterion, options.delta)
    except UnsupportedCriterionError as e:
        f, msg = _split(str(e), "criterion")
        raise InputError(f, msg) from None
    if options.start == "warm_start" and req.warm_start is None:
        raise InputError("warm_start", "is required with options.start = 'warm_start'")
    if options.solver is not None and spec.name == "cvxpy":
        import cvxpy

        if options.solver.upper() not in cvxpy.installed_solvers():
            raise InputError("options.solver", f"cvxpy solver {options.solver!r} is not installed; installed: "
                             f"{sorted(cvxpy.installed_solvers())}")
    limits = None
    if req.limits is not None:
        lo, up = req.limits.lower, req.limits.upper
        _check_length(lo, m, "limits.lower", "one per joint")
        _check_length(up, m, "limits.upper", "one per joint")
        bad = [k for k in range(m) if not lo[k] < up[k]]
        if bad:
            raise InputError(f"limits.lower[{bad[0]}]", "must be below limits.upper")
        limits = (lo, up)
    return Plan(robot, spec, criterion, options, limits)


def problem_for(p: Plan, state: State, wrench, warm_start, prefix: str = "", item=None):
    """The allocation problem of one step (InputError naming the field on bad input)."""
    check_state(p.robot, state, prefix, item)
    if warm_start is not None:
        _check_length(warm_start, p.robot.m, "warm_start", "one per joint")
    try:
        return build_problem(p.robot, state.steering, wrench, state.joint_velocity, p.criterion,
                             twist=state.twist, limits=p.limits, warm_start=warm_start, options=p.options)
    except AllocationInputError as e:
        f = _FIELD_MAP.get(e.field, e.field)
        if f.startswith("state."):
            f = prefix + f
        raise InputError(f, str(e).split(": ", 1)[-1], item=item) from None
    except ValueError as e:  # a check inside the robot model
        f, msg = _split(str(e), "state")
        f = _FIELD_MAP.get(f, f)
        raise InputError(prefix + f if f.startswith("state.") else f, msg, item=item) from None


def solve(p: Plan, problem, has_velocity: bool, item=None):
    """Solve one problem on the plan's backend; any failure inside the backend is that backend's."""
    name = p.spec.name
    try:
        solver = p.robot.workspace(("backend", name), p.spec.create)
    except Exception as e:  # noqa: BLE001 - an import or set-up failure of the backend
        raise BackendUnavailable(name, f"cannot be loaded: {type(e).__name__}: {e}", item=item) from None
    try:
        result = solve_with(solver, name, problem, has_velocity=has_velocity)
    except TimeLimitReached as e:
        raise TimeLimitError(f"backend {e.backend!r}: {e.message}", backend=e.backend, item=item) from None
    except BackendFailure as e:
        raise BackendError(e.backend, e.message, item=item) from None
    except AllocationInputError as e:  # a backend's own input check
        raise InputError(_FIELD_MAP.get(e.field, e.field), str(e).split(": ", 1)[-1], item=item) from None
    except Exception as e:  # noqa: BLE001 - a crash inside the backend on a validated problem
        raise BackendError(name, f"{type(e).__name__}: {e}", item=item) from None
    tau = np.asarray(result.torques, dtype=float)
    if tau.shape != (problem.m,) or not np.all(np.isfinite(tau)):
        raise BackendError(name, "returned non-finite torques", item=item)
    if np.any(tau < problem.lower) or np.any(tau > problem.upper):  # solve_with clips: never expected
        raise BackendError(name, "returned torques outside the limits", item=item)
    return result


def _finite(x):
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def to_response(result, problem) -> AllocateResponse:
    d = {
        "torques": [float(t) for t in result.torques],
        "status": result.status,
        "objective": _finite(result.objective),
        "criterion": result.criterion,
        "backend": result.backend,
        "iterations": None if result.iterations is None else int(result.iterations),
        "solve_time_ms": float(result.solve_time_ms),
        "wrench_residual": float(result.wrench_residual),
        "optimality": _finite(result.optimality),
        "limits": {"lower": problem.lower.tolist(), "upper": problem.upper.tolist()},
    }
    notes = [result.message] if result.message else []
    if d["objective"] is None:
        notes.append(f"objective is {result.objective} (not finite): the torques touch a limit, where the "
                     f"{result.criterion} barrier is infinite")
    if result.status == "saturated" and result.unallocated_wrench is not None:
        d["unallocated_wrench"] = [float(v) for v in result.unallocated_wrench]
    if result.power is not None:
        pw = result.power._asdict()
        d["power"] = {k: float(pw[k]) for k in ("output", "loss", "total")}
    if notes:
        d["message"] = "; ".join(notes)
    return AllocateResponse(**d)


def allocate_one(req: AllocateRequest, cache: RobotCache, settings: Settings) -> AllocateResponse:
    p = plan(req, cache, settings)
    problem = problem_for(p, req.state, req.wrench, req.warm_start)
    has_velocity = req.state.joint_velocity is not None or req.state.twist is not None
    result = solve(p, problem, has_velocity)
    _check_time(result.solve_time_ms, settings, p, 0, 1)
    return to_response(result, problem)


def _check_time(total_ms: float, settings: Settings, p: Plan, k: int, count: int) -> None:
    """The solve-time cap: passed to the backends as options.time_limit (those that honour it stop), and
    checked here on the time actually spent, so that no backend can exceed it unnoticed."""
    cap = settings.solve_time_limit
    if total_ms > cap * 1e3:
        where = "" if count == 1 else f" after {k + 1} of {count} items"
        raise TimeLimitError(f"solving took {total_ms / 1e3:.3g} s{where}, over the solve-time cap of {cap} s "
                             f"(PCW_SOLVE_TIME_LIMIT)", backend=p.spec.name, item=None if count == 1 else k)


def allocate_batch(req: BatchRequest, cache: RobotCache, settings: Settings) -> BatchResponse:
    if len(req.items) > settings.max_batch:
        raise InputError("items", f"at most {settings.max_batch} items per batch, got {len(req.items)}")
    p = plan(req, cache, settings)
    # every item is validated before anything is solved
    problems = [problem_for(p, it.state, it.wrench, req.warm_start if k == 0 else None, f"items[{k}].", k)
                for k, it in enumerate(req.items)]
    results, previous, total = [], None, 0.0
    for k, (it, problem) in enumerate(zip(req.items, problems)):
        if previous is not None:  # chain the warm start from the previous result
            problem = dataclasses.replace(problem, warm_start=np.array(previous, dtype=float))
        has_velocity = it.state.joint_velocity is not None or it.state.twist is not None
        result = solve(p, problem, has_velocity, item=k)
        total += result.solve_time_ms
        _check_time(total, settings, p, k, len(problems))  # the items share the cap
        results.append(to_response(result, problem))
        previous = result.torques
    return BatchResponse(results=results, solve_time_ms=total)
