"""`Allocator` and `allocate()`: the one allocation interface (docs/spec.md sections 7 and 8).

Shaped after PX4's ControlAllocation: an `Allocator` is built once for a robot, a criterion, a backend and
options (everything that does not change from one control tick to the next is validated and prepared
there), and `step()` is called every tick with the state and the wanted wrench. It warm-starts from the
previous step, owns its backend's workspace, and serves one thread at a time. `allocate()` is the one-shot
convenience: exactly a fresh `Allocator(...).step(...)`.

`run` is one allocation on a backend: the fixed joints taken out (allocator/fixed.py), the backend's
solve, the saturation step and the shared post-processing (allocator/postprocess.py: `saturate`, `finish`).
The options and their checks are in allocator/options.py.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping, Sequence
from functools import partial
from typing import TypeVar

import numpy as np

from .backends import Backend, BackendSpec, backend_spec, backend_specs, check_supports, installed_backends
from .batch import BatchResult, BatchRows, assemble_batch, batch_states
from .criteria import DEFAULT_ZONE_WEIGHT, Criterion, CriterionInfo, criterion_info
from .errors import AllocationInputError, BackendFailure, TimeLimitReached
from .feasibility import wrench_capacity, wrench_tolerance
from .fixed import FIXED_WIDTH, fixed_mask, reduce_fixed
from .options import DEFAULT_OPTIONS, OPTION_CHECKS, OPTION_NAMES, START_NAMES, _positive, make_options
from .postprocess import finish, recovered, saturate
from .problem import AllocationProblem, AllocationResult, Options, Solution
from .robot import Robot, circle_box, load_robot
from .traction import Contact, TippingError
from .validation import MAX_MAGNITUDE, bounded_vector, bounded_vectors, finite_vector, state_row

# re-exported: the names callers have imported from here (the options, the fixed-joint reduction, finish)
__all__ = ["Allocator", "allocate", "build_problem", "solve_with", "run", "make_options", "finish", "saturate",
           "fixed_mask", "reduce_fixed", "FIXED_WIDTH", "OPTION_CHECKS", "OPTION_NAMES", "DEFAULT_OPTIONS",
           "START_NAMES", "circle_backends", "step_limits", "check_failed_joints", "bound_criterion",
           "circle_limits", "warm_up"]

VectorLike = Sequence[float] | np.ndarray
_T = TypeVar("_T")


# --- the per-step problem ----------------------------------------------------------------------------------
def step_limits(robot: Robot, limits: object, qd: np.ndarray | None,
                phi: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The box of one step: the override (lower, upper) if given, else the robot's (Eq. 33, at the steering
    phi for a robot whose loads move with it)."""
    if limits is None:
        return robot.torque_limits(qd, phi)
    if isinstance(limits, Mapping):
        limits = (limits.get("lower"), limits.get("upper"))
    if not isinstance(limits, (Sequence, np.ndarray)) or len(limits) != 2:
        raise AllocationInputError("limits", "must be a pair (lower, upper) of torque lists")
    lower = bounded_vector(limits[0], robot.m, "limits.lower")
    upper = bounded_vector(limits[1], robot.m, "limits.upper")
    bad = np.flatnonzero(lower > upper)
    if bad.size:
        raise AllocationInputError(f"limits.lower[{int(bad[0])}]", "must not be above limits.upper (equal: a "
                                   "motor stuck at that torque)")
    return lower, upper


def check_failed_joints(failed: object, m: int) -> tuple[int, ...]:
    """failed_joints as sorted distinct joint indices in [0, m), or AllocationInputError("failed_joints")."""
    if failed is None:
        return ()
    if isinstance(failed, (str, bytes, Mapping)) or not isinstance(failed, (Sequence, np.ndarray)):
        raise AllocationInputError("failed_joints", f"must be a list of joint indices, got {failed!r}")
    out = set()
    for k, j in enumerate(failed):
        if isinstance(j, bool) or not isinstance(j, (int, np.integer)) or not 0 <= j < m:
            raise AllocationInputError(f"failed_joints[{k}]", f"must be a joint index from 0 to {m - 1}, got {j!r}")
        out.add(int(j))
    return tuple(sorted(out))


def build_problem(robot: Robot, steering: VectorLike, wrench: VectorLike, joint_velocity: VectorLike | None = None,
                  criterion: str = "energy", *, twist: VectorLike | None = None, limits: object = None,
                  warm_start: VectorLike | None = None, options: Options | None = None,
                  failed_joints: Sequence[int] | None = None,
                  acceleration: VectorLike | None = None) -> AllocationProblem:
    """The allocation problem of one control step (what `Allocator.step` hands its backend)."""
    options = options or DEFAULT_OPTIONS
    info = criterion_info(criterion)
    weights = _joint_weights(options, robot.m)
    ws = None if warm_start is None else finite_vector(warm_start, robot.m, "warm_start")
    return _problem(robot, bound_criterion(robot, info, options, weights), options, steering, wrench,
                    joint_velocity, twist, limits, ws, check_failed_joints(failed_joints, robot.m), acceleration)


def _joint_weights(options: Options, m: int) -> np.ndarray:
    """options.weights as a read-only array (ones when not given), checked against the joint count."""
    if options.weights is None:
        w = np.ones(m)
        w.flags.writeable = False
        return w
    if len(options.weights) != m:
        raise AllocationInputError("options.weights", f"must have {m} values (one per joint), got "
                                   f"{len(options.weights)}")
    w = np.array(options.weights)
    w.flags.writeable = False
    return w


def bound_criterion(robot: Robot, info: CriterionInfo, options: Options, weights: np.ndarray) -> Criterion:
    """The criterion with the robot's coefficients and the options (delta, weights, zone weight), on the
    robot's static limits at rest: what each step binds to its own limits and joint velocities
    (Criterion.on)."""
    lower, upper = robot.static_limits
    return Criterion(info.name, lower, upper, np.zeros(robot.m), robot.kappa_a, robot.kappa_b,
                     delta=options.delta, weights=weights,
                     zone_weight=options.zone_weight if options.zone_weight is not None else DEFAULT_ZONE_WEIGHT)


def _problem(robot: Robot, base: Criterion, options: Options, steering, wrench, joint_velocity, twist, limits,
             ws: np.ndarray | None, failed: tuple[int, ...] = (), acceleration=None) -> AllocationProblem:
    """The problem of one step; base: bound_criterion's; ws: the warm start, already checked (finite_vector)
    or our own torques."""
    state = None  # a control step's steering, wrench and joint velocities, checked together
    if joint_velocity is not None and twist is None:
        state = bounded_vectors((steering, robot.n), (wrench, 3), (joint_velocity, robot.m))
    if state is not None:
        phi, F, qd_given = state
    else:  # one by one, for the error that names the field
        phi = bounded_vector(steering, robot.n, "steering")
        F = bounded_vector(wrench, 3, "wrench")
    C = robot.constraint_matrix_of(phi)
    if joint_velocity is not None and twist is not None:
        raise AllocationInputError("twist", "give joint_velocity or twist, not both")
    if state is not None:
        qd = qd_given
    elif joint_velocity is not None:
        qd = bounded_vector(joint_velocity, robot.m, "joint_velocity")
    elif twist is not None:
        qd = C @ bounded_vector(twist, 3, "twist")
    else:
        qd = None
    qdz = np.zeros(robot.m) if qd is None else qd
    contact = None
    if robot.traction_model == "circle":
        lower, upper, contact = circle_limits(robot, limits, qd, F, acceleration, phi)
    elif limits is None and (qd is None or not robot.limits_depend_on_velocity) and not robot.limits_depend_on_steering:
        lower, upper = robot.static_limits
        if acceleration is not None:  # only circle traction uses it; still checked
            bounded_vector(acceleration, 3, "acceleration")
    else:
        lower, upper = step_limits(robot, limits, qd, phi)
        if acceleration is not None:
            bounded_vector(acceleration, 3, "acceleration")
    if failed:  # docs/spec.md section 8: a failed motor gives exactly zero torque
        lower, upper = lower.copy(), upper.copy()
        lower[list(failed)] = upper[list(failed)] = 0.0
    if qd is not None and robot.has_friction:
        # Eq. 8: the motors also supply joint friction; C^T (tau - tau_f) = F  <=>  C^T tau = F + C^T tau_f
        F = F + C.T @ robot.joint_friction(qd)
    gear = robot.transmission
    if gear is not None:  # the motors' problem (Eq. G3): C_m = G C, q_dot_m = G q_dot; limits are the motors'
        C, qdz = gear.motor_matrix(C), gear.motor_velocity(qdz)
    crit = base.on(lower, upper, qdz)
    if options.start == "warm_start" and ws is None:
        raise AllocationInputError("warm_start", "is required with options.start = 'warm_start'")
    key: tuple = (robot.m, crit.name, options.delta > 0, qd is not None)
    if contact is not None:
        key += (contact.signature,)
    return AllocationProblem(C=C, wrench=F, lower=lower, upper=upper, joint_velocity=qdz, criterion=crit,
                             options=options, warm_start=ws, scaling=robot.motor_lever, structure_key=key,
                             velocity_known=qd is not None, contact=contact, transmission=gear)


def circle_limits(robot: Robot, limits: object, qd: np.ndarray | None, wrench: np.ndarray,
                  acceleration: object, phi: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, Contact]:
    """Circle traction (docs/model.md, Eqs. T1-T7): the normal forces with load transfer, the limits (the
    override or the robot's base limits, within the circles' box |tau_j| <= mu N_i lever_j) and the circles
    of the wheels that carry load (a lifted wheel's joints get lower = upper = 0: fixed, carrying nothing)."""
    base = robot.base_limits(qd) if limits is None else step_limits(robot, limits, qd)
    acc = None if acceleration is None else bounded_vector(acceleration, 3, "acceleration")
    try:
        N, lifted = robot.normal_forces(acc, wrench, phi)
    except TippingError as e:
        field = "acceleration" if acc is not None else "wrench"
        what = "this acceleration" if acc is not None else "the wrench's acceleration (force / total mass)"
        raise AllocationInputError(field, f"{what} tips the robot over at com_height = {robot.com_height:g} m "
                                   f"({e}): no traction can be allocated") from None
    bound = robot.mu * N
    lower, upper = circle_box(base[0], base[1], np.repeat(bound, 2), robot.motor_lever)
    wheels = np.flatnonzero(N > 0)
    if robot.transmission is None:
        inv = np.column_stack([1.0 / robot.radius, 1.0 / robot.offset])
    else:  # a geared wheel's contact force per motor torque, |n| / lever (Eq. G5; only diagonal G with circles)
        inv = (1.0 / robot.motor_lever).reshape(-1, 2)
    contact = Contact(np.column_stack([2 * wheels, 2 * wheels + 1]), inv[wheels], bound[wheels], N, inv,
                      robot.mu, lifted)
    return lower, upper, contact


def run(backend: Backend, name: str, problem: AllocationProblem, none_fixed: bool = False,
        recover: bool = True) -> AllocationResult:
    """One allocation on a backend: fixed joints taken out, the backend's solve, the saturation step, and the
    shared post-processing (finish, with the certificate). What `Allocator.solve`, `allocate` and the studies'
    `solve_with` run. none_fixed: the caller knows no joint is fixed (the robot's own limits, checked once).
    recover: when the backend fails (BackendFailure; TimeLimitReached only where the limit was the backend's
    own budget, not options.time_limit) or its "optimal" answer fails the certificate, ask the FALLBACKS in
    turn (allocator/postprocess.py: `recovered`)."""
    t0 = time.perf_counter()
    try:
        result = _run_once(backend, name, problem, none_fixed, t0)
    except BackendFailure as failure:
        # a time limit of the caller's is final; a backend's own budget (no options.time_limit) is not
        if not recover or (isinstance(failure, TimeLimitReached) and problem.options.time_limit is not None):
            raise
        return recovered(name, problem, t0, partial(run, recover=False), None, failure)
    if recover and result.status == "optimal" and not result.certified and not result.converged:
        return recovered(name, problem, t0, partial(run, recover=False), result, None)
    return result


def _run_once(backend: Backend, name: str, problem: AllocationProblem, none_fixed: bool,
              t0: float) -> AllocationResult:
    traction = "box"
    if problem.contact is not None:
        problem, traction = _with_traction(backend, name, problem)
    fixed = None if none_fixed else fixed_mask(problem.lower, problem.upper)
    full = None
    sub = problem
    if fixed is not None and fixed.any():
        sub, tau_x = reduce_fixed(problem, fixed)
        full = (problem, fixed, tau_x)
    sol = backend.solve(sub) if sub.m else Solution(np.zeros(0), "infeasible", 0)
    saturated = None
    if sol.status == "infeasible":
        if sub.m:
            deadline = None if sub.options.time_limit is None else t0 + sub.options.time_limit
            sol, saturated = saturate(backend, name, sub, sol, deadline)
        elif float(np.abs(sub.wrench).max()) > wrench_tolerance(problem.C, problem.wrench, problem.lower,
                                                                 problem.upper):
            saturated = (np.zeros(0), np.eye(3))
        else:
            sol = Solution(np.zeros(0), "optimal", 0)
    result = finish(sol, name, sub, (time.perf_counter() - t0) * 1e3, saturated, full, traction)
    if problem.transmission is not None:  # the joints' torques tau = G^T tau_m (Eq. G2) beside the motors'
        result = _replace(result, joint_torques=problem.transmission.joint_torques(result.torques))
    return result


def _with_traction(backend: Backend, name: str, problem: AllocationProblem) -> tuple[AllocationProblem, str]:
    """The problem as this backend solves the friction circles: "cone" backends (second-order cones),
    "interior" backends (gpm, newton: solvers.circles) and "projection" (dual) exactly ("circle"), "polygon"
    backends with the inscribed options.polygon_sides-gon ("polygon"); others cannot."""
    kind = getattr(backend, "circle", "")
    contact = problem.contact
    if kind == "polygon" and contact is not None:
        import dataclasses
        contact = dataclasses.replace(contact, polygon=problem.options.polygon_sides)
        key = tuple(problem.structure_key[:-1]) + (contact.signature,)
        return _replace(problem, contact=contact, structure_key=key), "polygon"
    if kind in EXACT_CIRCLE_KINDS:
        return problem, "circle"
    raise AllocationInputError("backend", f"backend {name!r} cannot solve traction.model = 'circle' (friction "
                               f"circles); backends that can: {circle_backends()}")


EXACT_CIRCLE_KINDS = ("cone", "interior", "projection")  # backend.circle values that solve the circles exactly


def circle_backends() -> list[str]:
    """The installed backends that solve friction circles (exactly or by polygons)."""
    specs = backend_specs(include_missing=False)
    return sorted(n for n in installed_backends() if n in specs and specs[n].circle)


def _replace(obj: _T, **changes: object) -> _T:
    return dataclasses.replace(obj, **changes)  # type: ignore[type-var]


def solve_with(solver: Backend, name: str, problem: AllocationProblem,
               has_velocity: bool | None = None) -> AllocationResult:
    """Run one backend on a built problem with the shared steps (the studies' entry point)."""
    if has_velocity is not None and has_velocity != problem.velocity_known:
        problem = _replace(problem, velocity_known=bool(has_velocity))
    return run(solver, name, problem, recover=False)


# --- Allocator ---------------------------------------------------------------------------------------------
class Allocator:
    """Build once, step every control tick (docs/spec.md section 8).

    `Allocator(robot, criterion="energy", backend="osqp", **options)` resolves the robot (a Robot, a preset
    name or an inline description), validates the criterion, the backend and the options (errors name the
    field), and creates the backend, whose solver workspace it owns. `step()` does only per-step work and
    warm-starts from the previous step's torques unless `warm_start=` is given; `reset()` forgets them.
    One Allocator serves one thread at a time: make one per thread or connection.
    """

    def __init__(self, robot: Robot | str | Mapping, criterion: str = "energy", backend: str = "osqp", *,
                 failed_joints: Sequence[int] | None = None, **options: object) -> None:
        self.robot: Robot = load_robot(robot)
        self.failed_joints: tuple[int, ...] = check_failed_joints(failed_joints, self.robot.m)
        self.info: CriterionInfo = criterion_info(criterion)
        self.options: Options = make_options(**options)
        self.spec: BackendSpec = backend_spec(backend)
        check_supports(self.spec, self.info.name, self.options.delta)
        if self.robot.traction_model == "circle" and not self.spec.circle:
            raise AllocationInputError("backend", f"backend {self.spec.name!r} cannot solve traction.model = "
                                       f"'circle' (friction circles: docs/solvers.md); backends that can: "
                                       f"{circle_backends()}")
        self._weights = _joint_weights(self.options, self.robot.m)
        self._criterion = bound_criterion(self.robot, self.info, self.options, self._weights)
        self._backend: Backend = self.spec.create()
        check = getattr(self._backend, "check", None)  # a backend's own option checks (e.g. cvxpy's solver)
        if check is not None:
            check(self.info, self.options)
        self._previous: np.ndarray | None = None
        # the backend's compiled control step (the dual's, solvers/dual_step.py), where it takes this robot
        make = getattr(self._backend, "compiled_step", None)
        self._compiled = None if make is None or self.options.start == "warm_start" else \
            make(self.robot, self._criterion, self.options, self.failed_joints)
        # the robot's own limits (most steps use them as they are) fix no joint: checked here, not per step
        self._static_free = not fixed_mask(*self.robot.static_limits).any()
        labels = {"joint_names": self.robot.joint_names, "warnings": self.robot.warnings}
        self._labels = {k: v for k, v in labels.items() if v}

    @property
    def criterion(self) -> str:
        return self.info.name

    @property
    def backend(self) -> str:
        return self.spec.name

    def problem(self, steering: VectorLike, wrench: VectorLike, joint_velocity: VectorLike | None = None, *,
                twist: VectorLike | None = None, limits: object = None, warm_start: VectorLike | None = None,
                failed_joints: Sequence[int] | None = None, time_limit: float | None = None,
                acceleration: VectorLike | None = None) -> AllocationProblem:
        """The problem `step` would solve (validated; the previous torques as warm start unless given)."""
        # the previous step's torques are this Allocator's own finite array: checked only when the caller's
        ws = self._previous if warm_start is None else finite_vector(warm_start, self.robot.m, "warm_start")
        failed = self.failed_joints if failed_joints is None else check_failed_joints(failed_joints, self.robot.m)
        options = self.options
        if time_limit is not None:
            limit = _positive(time_limit, "time_limit")
            if options.time_limit is None or limit < options.time_limit:
                options = _replace(options, time_limit=limit)
        return _problem(self.robot, self._criterion, options, steering, wrench, joint_velocity, twist, limits,
                        ws, failed, acceleration)

    def solve(self, problem: AllocationProblem) -> AllocationResult:
        """Solve a built problem on this Allocator's backend, with the shared steps; remembers the torques."""
        static = self.robot.static_limits
        none_fixed = self._static_free and problem.lower is static[0] and problem.upper is static[1]
        result = run(self._backend, self.spec.name, problem, none_fixed)
        self._previous = result.torques
        if self._labels:  # the robot's joint names and warnings
            result = _replace(result, **self._labels)
        return result

    def step(self, steering: VectorLike, wrench: VectorLike, joint_velocity: VectorLike | None = None, *,
             twist: VectorLike | None = None, limits: object = None, warm_start: VectorLike | None = None,
             failed_joints: Sequence[int] | None = None, time_limit: float | None = None,
             acceleration: VectorLike | None = None) -> AllocationResult:
        """One control tick: torques meeting `wrench` within the limits at least criterion cost.

        steering: n angles (rad); wrench: (f_x, f_y, m_z); joint_velocity (2n) or twist (3): optional, feed
        [tau qdot]+ and the reported power; limits: an optional (lower, upper) override for this step;
        warm_start: torques to start from instead of the previous step's; failed_joints: motors that give no
        torque in this step (default: the Allocator's); time_limit: this step's budget (s), when shorter than
        options.time_limit (a control loop's remaining tick, a service's remaining deadline); acceleration:
        the platform's (a_x, a_y, omega_dot) in the body frame, for circle traction's load transfer (default:
        the wrench's force over the total mass).
        """
        compiled = self._compiled
        if compiled is not None and twist is None and limits is None and failed_joints is None \
                and acceleration is None:
            t0 = time.perf_counter()
            known = joint_velocity is not None
            state = state_row(steering, wrench, joint_velocity if known else compiled.at_rest, self.robot.n,
                              self.robot.m)
            if time_limit is not None:
                _positive(time_limit, "time_limit")
            ws = None if warm_start is None else finite_vector(warm_start, self.robot.m, "warm_start")
            if state is not None:
                result = compiled.step(state, known, t0, ws)
                if result is not None:
                    self._previous = result.torques
                    return result
        return self.solve(self.problem(steering, wrench, joint_velocity, twist=twist, limits=limits,
                                       warm_start=warm_start, failed_joints=failed_joints, time_limit=time_limit,
                                       acceleration=acceleration))

    def step_many(self, steering: Sequence[VectorLike], wrench: Sequence[VectorLike],
                  joint_velocity: Sequence[VectorLike | None] | None = None, *,
                  twist: Sequence[VectorLike | None] | None = None, limits: object = None,
                  warm_start: VectorLike | None = None,
                  acceleration: Sequence[VectorLike | None] | None = None,
                  after_each: Callable[[int, AllocationResult], None] | None = None,
                  time_limit: float | None = None) -> list[AllocationResult]:
        """`step` over a sequence of states, chained (each warm-started from the one before; the first from
        `warm_start` or the previous step). Every state is validated before anything is solved; an input
        error names the item (`items[k].steering`), a BackendFailure carries `item = k`. `after_each(k,
        result)` runs after each step (it may raise to stop the sequence, e.g. on a time budget); time_limit:
        the whole sequence's budget (s), each step getting what is left of it."""
        count = len(steering)
        if len(wrench) != count:
            raise AllocationInputError("wrench", f"must have one wrench per state ({count}), got {len(wrench)}")
        for key, seq in (("joint_velocity", joint_velocity), ("twist", twist), ("acceleration", acceleration)):
            if seq is not None and len(seq) != count:
                raise AllocationInputError(key, f"must have one entry per state ({count}), got {len(seq)}")
        problems = []
        for k in range(count):
            try:
                problems.append(_problem(self.robot, self._criterion, self.options, steering[k], wrench[k],
                                         None if joint_velocity is None else joint_velocity[k],
                                         None if twist is None else twist[k], limits, None, self.failed_joints,
                                         None if acceleration is None else acceleration[k]))
            except AllocationInputError as e:
                raise AllocationInputError(f"items[{k}].{e.field}", e.message) from None
        previous = self._previous if warm_start is None else finite_vector(warm_start, self.robot.m, "warm_start")
        deadline = None if time_limit is None else time.perf_counter() + _positive(time_limit, "time_limit")
        results = []
        for k, problem in enumerate(problems):
            if previous is not None:
                problem = _with_warm_start(problem, previous)
            if deadline is not None:
                left = max(deadline - time.perf_counter(), 1e-9)
                if problem.options.time_limit is None or left < problem.options.time_limit:
                    problem = _replace(problem, options=_replace(problem.options, time_limit=left))
            try:
                results.append(self.solve(problem))
            except BackendFailure as e:
                e.item = k
                raise
            previous = results[-1].torques
            if after_each is not None:
                after_each(k, results[-1])
        return results

    @property
    def solves_batches(self) -> bool:
        """Whether step_batch runs the states through the backend's compiled control step in one compiled loop
        (the dual's) rather than stepping them one by one."""
        return self._compiled is not None

    def step_batch(self, steering: np.ndarray | Sequence[VectorLike], wrench: np.ndarray | Sequence[VectorLike],
                   joint_velocity: np.ndarray | Sequence[VectorLike] | None = None, *,
                   twist: np.ndarray | Sequence[VectorLike] | None = None) -> BatchResult:
        """N independent states at once (docs/spec.md section 9): steering (N, n), wrench (N, 3), joint_velocity (N, m)
        or twist (N, 3). No state is warm-started from another (nor from the previous step); each answer is the
        one `step` gives that state. A backend with a batch solver (dual) solves the states it can take whole in
        one compiled loop (allocator/batch.py); the others go through `step`'s path one by one. With a transmission
        `torques` are the motor torques and `joint_torques` each row's G^T tau_m, as `step`'s."""
        t0 = time.perf_counter()
        robot = self.robot
        phi, F, qd = batch_states(robot, steering, wrench, joint_velocity, twist)
        compiled = self._compiled
        rows = compiled.steps(phi, F, qd) if compiled is not None else \
            BatchRows.none_solved(F.shape[0], robot.m, qd is not None)

        def step(k: int) -> AllocationResult:
            try:
                return run(self._backend, self.spec.name, _problem(
                    robot, self._criterion, self.options, phi[k], F[k], None if qd is None else qd[k], None,
                    None, None, self.failed_joints))
            except BackendFailure as e:
                e.item = k
                raise

        return assemble_batch(rows, step, self.info.name, self.spec.name,
                              lambda: (time.perf_counter() - t0) * 1e3, robot.transmission)

    def reset(self) -> None:
        """Forget the warm start and whatever the backend carried over: the next step answers as a fresh
        Allocator's would."""
        self._previous = None
        reset = getattr(self._backend, "reset", None)
        if reset is not None:
            reset()

    def __repr__(self) -> str:
        return f"Allocator(robot={self.robot.name!r}, criterion={self.criterion!r}, backend={self.backend!r})"


def _with_warm_start(problem: AllocationProblem, tau: np.ndarray) -> AllocationProblem:
    return _replace(problem, warm_start=np.asarray(tau, dtype=float))


def warm_up(robot: Robot | str | Mapping = "paper-4pcw") -> dict[str, float]:
    """Steps of every installed backend whose control step is compiled (BackendSpec.compiled_step): numba
    compiles its kernels, or loads them from its on-disk cache, now rather than in a control loop's or a
    service's first step (which the service does before it answers). One step within reach and a batch of one
    (the compiled step), and one step beyond reach (the Python path the compiled step hands it to: the
    backend's own kernel entry and the saturation step, ~15 s to compile on a fresh install, longer than a
    request's deadline). Returns {backend: seconds taken}."""
    taken = {}
    specs = backend_specs(include_missing=False)
    for name in installed_backends():
        spec = specs.get(name)
        if spec is None or not spec.compiled_step:
            continue
        t0 = time.perf_counter()
        alloc = Allocator(robot, "energy", name)
        n, m = alloc.robot.n, alloc.robot.m
        alloc.step(np.zeros(n), [1.0, 0.0, 0.0], np.zeros(m))
        alloc.step_batch(np.zeros((1, n)), [[1.0, 0.0, 0.0]], np.zeros((1, m)))
        beyond = 2.0 * wrench_capacity(alloc.robot.constraint_matrix_of(np.zeros(n)), *alloc.robot.static_limits)
        alloc.step(np.zeros(n), [min(beyond + 1.0, MAX_MAGNITUDE), 0.0, 0.0], np.zeros(m))
        taken[name] = time.perf_counter() - t0
    return taken


def allocate(robot: Robot | str | Mapping, steering: VectorLike | None = None, wrench: VectorLike | None = None,
             joint_velocity: VectorLike | None = None, criterion: str = "energy", backend: str = "osqp", *,
             twist: VectorLike | None = None, limits: object = None, warm_start: VectorLike | None = None,
             failed_joints: Sequence[int] | None = None, acceleration: VectorLike | None = None,
             **options: object) -> AllocationResult:
    """Joint torques meeting the wrench within the limits at least criterion cost (docs/spec.md sections 4 and 7).

    The one-shot convenience: exactly `Allocator(robot, criterion, backend, **options).step(...)`, so it
    builds the backend's workspace on every call; a control loop keeps an `Allocator` instead.
    robot: a Robot, a preset name or an inline description. steering: n angles (rad). wrench: (f_x, f_y,
    m_z). joint_velocity (2n) or twist (3): optional, feeds [tau qdot]+ and the reported power. limits:
    optional (lower, upper) override. warm_start: a previous torque vector. options: delta, tolerance,
    max_iterations, time_limit, weights, zone_weight, start, preconditioner, solver.
    """
    return Allocator(robot, criterion, backend, failed_joints=failed_joints, **options).step(
        steering, wrench, joint_velocity, twist=twist, limits=limits, warm_start=warm_start,
        acceleration=acceleration)
