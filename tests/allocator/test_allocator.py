"""`Allocator` (docs/spec.md section 8): built once, stepped every tick, the same answers as `allocate()`.

Independent facts used: a fresh Allocator per step (no carried state), `allocate()`, the serial answers of
the same steps (for threads), the paper trajectory's own wrench (each result meets it), and the fact that
a warm start cannot lengthen gpm's descent on a smooth trajectory."""

from __future__ import annotations

import threading
from dataclasses import fields

import numpy as np
import pytest

from allocator import (
    AllocationInputError,
    AllocationResult,
    Allocator,
    AllocatorError,
    BackendFailure,
    RobotDescriptionError,
    TimeLimitReached,
    UnknownBackendError,
    allocate,
    load_robot,
)
from allocator.kinematics import constraint_matrix
from allocator.trajectory import trajectory_states

BACKENDS = ["osqp", "clarabel", "cvxpy", "newton", "gpm", "daqp", "qpsolvers:daqp"]
COMPARED = [f.name for f in fields(AllocationResult)
            if f.name not in ("solve_time_ms", "optimality_measure", "objective_measure", "power_measure")]
COMPARED += ["objective", "power"]  # evaluated on access


@pytest.fixture(scope="module")
def traj():
    robot = load_robot("paper-4pcw")
    return robot, trajectory_states(robot, duration=12.0)


def same(a: AllocationResult, b: AllocationResult) -> None:
    """Bit for bit, every field but the wall-clock time."""
    for name in COMPARED:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            assert np.array_equal(x, y), name
        else:
            assert x == y or (x != x and y != y), (name, x, y)  # NaN == NaN here
    assert a.optimality == b.optimality or np.isnan(a.optimality) and np.isnan(b.optimality)


@pytest.mark.parametrize("backend", BACKENDS)
def test_fresh_step_equals_allocate_bit_for_bit(traj, backend):
    robot, st = traj
    k = 40
    args = (st.steering[k], 20 * st.wrench[k], st.joint_velocity[k])
    same(Allocator(robot, "energy", backend).step(*args), allocate(robot, *args, criterion="energy", backend=backend))


@pytest.mark.parametrize("backend", BACKENDS)
def test_reset_answers_as_a_fresh_allocator(traj, backend):
    """After reset() nothing of the earlier steps is left: the next answer is a new Allocator's, bit for bit
    (osqp: to 1e-7 N m, since a reset keeps the set-up's problem scaling; its iterates and rho start anew)."""
    robot, st = traj
    alloc = Allocator(robot, "energy", backend)
    for k in range(0, 60, 3):
        alloc.step(st.steering[k], 20 * st.wrench[k], st.joint_velocity[k])
    alloc.reset()
    args = (st.steering[70], 20 * st.wrench[70], st.joint_velocity[70])
    a, b = alloc.step(*args), Allocator(robot, "energy", backend).step(*args)
    if backend == "osqp":
        assert np.max(np.abs(a.torques - b.torques)) <= 1e-7 and a.status == b.status
        assert abs(a.objective - b.objective) <= 1e-9 * (1 + abs(b.objective))
    else:
        same(a, b)


@pytest.mark.parametrize("backend", ["osqp", "newton", "clarabel", "daqp"])
def test_stepping_meets_every_wrench_and_matches_fresh_answers(traj, backend):
    """Along the trajectory the warm-started Allocator meets each step's wrench and reaches the optimum a
    fresh one reaches (warm starts change iterations, not the answer beyond the solvers' tolerance)."""
    robot, st = traj
    alloc = Allocator(robot, "energy", backend)
    for k in range(0, len(st.steering), 4):
        F = 20 * st.wrench[k]
        r = alloc.step(st.steering[k], F, st.joint_velocity[k])
        C = constraint_matrix(robot.x, robot.y, robot.radius, robot.offset, st.steering[k])
        assert np.max(np.abs(C.T @ r.torques - F)) <= 1e-8 * (1 + np.max(np.abs(F)))
        fresh = allocate(robot, st.steering[k], F, st.joint_velocity[k], backend=backend)
        assert abs(r.objective - fresh.objective) <= 1e-6 * (1 + abs(fresh.objective))


def test_warm_start_carried_between_steps(traj):
    """The paper's gpm started from the previous step (Eq. 40) needs fewer iterations than from Scheme 2."""
    robot, st = traj
    alloc = Allocator(robot, "energy", "gpm", delta=0.1, preconditioner="none")
    warm, cold = [], []
    for k in range(1, 40):
        args = (st.steering[k], st.wrench[k], st.joint_velocity[k])
        warm.append(alloc.step(*args).iterations)
        cold.append(allocate(robot, *args, backend="gpm", delta=0.1, preconditioner="none").iterations)
    assert np.mean(warm) < np.mean(cold)


def test_step_many_equals_chained_steps(traj):
    robot, st = traj
    ks = range(10, 30)
    a = Allocator(robot, "energy", "newton")
    many = a.step_many([st.steering[k] for k in ks], [st.wrench[k] for k in ks], [st.joint_velocity[k] for k in ks])
    b = Allocator(robot, "energy", "newton")
    for k, r in zip(ks, many):
        same(r, b.step(st.steering[k], st.wrench[k], st.joint_velocity[k]))


def test_step_many_validates_every_item_before_solving(traj):
    robot, st = traj
    a = Allocator(robot, "energy", "osqp")
    with pytest.raises(AllocationInputError) as e:
        a.step_many([st.steering[0], [0.0, 0.0]], [st.wrench[0], st.wrench[1]])
    assert e.value.field == "items[1].steering"
    assert a._previous is None  # nothing was solved


@pytest.mark.parametrize("backend", ["osqp", "newton", "clarabel", "daqp"])
def test_one_allocator_per_thread_gives_the_serial_answers(traj, backend):
    robot, st = traj
    ks = list(range(0, 80, 2))
    serial = [a.torques for a in Allocator(robot, "energy", backend).step_many(
        [st.steering[k] for k in ks], [st.wrench[k] for k in ks], [st.joint_velocity[k] for k in ks])]
    out: dict[int, list] = {}

    def run(t):
        alloc = Allocator(robot, "energy", backend)
        out[t] = [alloc.step(st.steering[k], st.wrench[k], st.joint_velocity[k]).torques for k in ks]

    threads = [threading.Thread(target=run, args=(t,)) for t in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    for t in range(4):
        assert all(np.array_equal(x, y) for x, y in zip(out[t], serial))


def test_allocate_from_many_threads(traj):
    robot, st = traj
    ref = [allocate(robot, st.steering[k], st.wrench[k], st.joint_velocity[k]).torques for k in range(8)]
    errors = []

    def run():
        for k in range(8):
            if not np.array_equal(allocate(robot, st.steering[k], st.wrench[k], st.joint_velocity[k]).torques, ref[k]):
                errors.append(k)

    threads = [threading.Thread(target=run) for _ in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert errors == []


def test_robot_is_immutable_and_holds_no_solver_state():
    robot = load_robot("paper-4pcw")
    assert load_robot("paper-4pcw") is robot  # presets built once, shared
    with pytest.raises(ValueError):
        robot.x[0] = 1.0
    with pytest.raises(ValueError):
        robot.static_limits[1][0] = 100.0
    assert not hasattr(robot, "workspace") and not hasattr(robot, "_lock")


@pytest.mark.parametrize("kwargs,field", [
    ({"backend": "nope"}, "backend"), ({"backend": ""}, "backend"), ({"criterion": "fastest"}, "criterion"),
    ({"criterion": "paper", "backend": "osqp"}, "criterion"), ({"backend": "gpm", "delta": 0.0}, "options.delta"),
    ({"delta": 1e-12}, "options.delta"), ({"delta": -1.0}, "options.delta"), ({"tolerance": 0}, "options.tolerance"),
    ({"weights": 5.0}, "options.weights"), ({"weights": [1.0] * 7}, "options.weights"),
    ({"max_iterations": 0}, "options.max_iterations"), ({"start": "middle"}, "options.start"),
    ({"bogus": 1}, "options.bogus"), ({"backend": "cvxpy", "solver": "NOPE"}, "options.solver"),
    ({"backend": "cvxpy", "solver": "SCIPY"}, "options.solver"),
    ({"backend": "cvxpy", "solver": "DAQP", "criterion": "energy_zone"}, "options.solver"),
])
def test_construction_validates_once_naming_the_field(kwargs, field):
    with pytest.raises(AllocationInputError) as e:
        Allocator("paper-4pcw", **kwargs)
    assert e.value.field == field and str(e.value).startswith(field + ": ")


@pytest.mark.parametrize("args,field", [
    (([0.0] * 3, [1, 0, 0]), "steering"), (([0.0] * 4, [1, 0]), "wrench"),
    (([0.0] * 4, [1, 0, float("nan")]), "wrench"), (([0.0] * 4, [1e9, 0, 0]), "wrench[0]"),
    (([0.0] * 4, [1, 0, 0], [1.0] * 7), "joint_velocity"),
    # with joint velocities the three are checked in one reduction; a failure still names its field
    (([0.0] * 4, [1e9, 0, 0], [0.0] * 8), "wrench[0]"), (([0.0] * 3 + [2e6], [1, 0, 0], [0.0] * 8), "steering[3]"),
    (([0.0] * 4, [1, 0, 0], [0.0] * 7 + [float("nan")]), "joint_velocity"),
    (("abcd", [1, 0, 0], [0.0] * 8), "steering"),
    (([0.0] * 4, [1, 0, 0], [0.0] * 7 + [-3e6]), "joint_velocity[7]"),
])
def test_step_validates_the_state_naming_the_field(args, field):
    with pytest.raises(AllocationInputError) as e:
        Allocator("paper-4pcw").step(*args)
    assert e.value.field == field


def test_one_error_tree():
    assert issubclass(AllocationInputError, AllocatorError) and issubclass(AllocationInputError, ValueError)
    assert issubclass(BackendFailure, AllocatorError) and issubclass(TimeLimitReached, BackendFailure)
    assert RobotDescriptionError is AllocationInputError and UnknownBackendError is AllocationInputError
    with pytest.raises(AllocationInputError) as e:
        load_robot({"wheels": [{"x": 0, "y": 0, "radius": 1e-300, "offset": 0.05}] * 2, "platform": {"mass": 1}})
    assert e.value.field == "wheels[0].radius"


def test_a_bug_in_a_backend_is_not_relabelled_as_a_solver_failure(monkeypatch):
    """A backend's own code raising (not its solver) propagates as what it is, not as BackendFailure."""
    alloc = Allocator("paper-4pcw", backend="osqp")

    def broken(problem):
        raise ZeroDivisionError("our bug")

    monkeypatch.setattr(alloc._backend, "solve", broken)
    with pytest.raises(ZeroDivisionError):
        alloc.step([0.0] * 4, [1.0, 0, 0])


@pytest.mark.parametrize("backend", ["osqp", "newton"])
def test_fixed_joints_found_on_every_step_beside_the_robots_own_limits(backend):
    """The Allocator checks the robot's own limits for fixed joints once, when built, and skips the per-step
    check only for steps that use exactly those limits: a failed motor (the Allocator's or a step's) and a
    limits override pinning a joint still come out at their fixed torque, step after step, with the other
    joints meeting the wrench."""
    robot = load_robot("paper-4pcw")
    lo, up = (np.array(v) for v in robot.static_limits)
    pinned_lo, pinned_up = lo.copy(), up.copy()
    pinned_lo[5] = pinned_up[5] = 0.7  # joint 5 stuck at 0.7 N m
    F = np.array([5.0, -2.0, 0.5])
    plain, failed = Allocator(robot, "energy", backend), Allocator(robot, "energy", backend, failed_joints=[2])
    for k in range(3):
        phi = [0.1 * k, 0.2, 0.3, 0.4]
        C = robot.constraint_matrix(phi)
        for r, joint, value in ((failed.step(phi, F), 2, 0.0),
                                (plain.step(phi, F, failed_joints=[6]), 6, 0.0),
                                (plain.step(phi, F, limits=(pinned_lo, pinned_up)), 5, 0.7)):
            assert r.torques[joint] == value and r.fixed_joints == (joint,)
            np.testing.assert_allclose(C.T @ r.torques, F, atol=1e-8)
        r = plain.step(phi, F)  # the robot's own limits again: nothing fixed
        assert r.fixed_joints == () and r.status == "optimal"


def test_finish_reuses_the_checked_residual_only_for_the_torques_checked():
    """solvers.qp.accept hands on r = F - C^T tau for torques it found finite and within the limits
    (Solution.checked); the shared post-processing starts its polish from it, with the same result bit for bit
    as computing it again, and ignores it when a backend replaced the torques after the check."""
    from allocator.interface import finish
    from allocator.problem import Solution
    from solvers.qp import accept

    robot = load_robot("paper-4pcw")
    phi, F, qd = [0.1, 0.2, 0.3, 0.4], [20.0, -5.0, 2.0], [1.0, -0.5, 2.0, 0.1, -1.0, 0.3, 0.2, 0.0]
    problem = Allocator(robot, "energy", "osqp").problem(phi, F, qd)
    tau = Allocator(robot, "energy", "clarabel").step(phi, F, qd).torques
    sol = accept(problem, tau.copy(), "test")
    assert sol.checked is not None and sol.checked[0] is sol.torques
    np.testing.assert_array_equal(sol.checked[1], problem.wrench - problem.C.T @ sol.torques)
    again = Solution(sol.torques.copy(), "optimal", sol.iterations)  # nothing checked: finish computes r
    a, b = finish(sol, "test", problem, 0.0), finish(again, "test", problem, 0.0)
    np.testing.assert_array_equal(a.torques, b.torques)
    assert a.wrench_residual == b.wrench_residual and a.joint_saturation.tolist() == b.joint_saturation.tolist()
    # 1e-9 beyond a limit: within accept's tolerance, so optimal, but nothing is handed on and finish clips
    import dataclasses
    upper = problem.upper.copy()
    upper[0] = tau[0] - 1e-9
    tight = dataclasses.replace(problem, upper=upper)
    beyond = accept(tight, tau.copy(), "test")
    assert beyond.status == "optimal" and beyond.checked is None
    assert finish(beyond, "test", tight, 0.0).torques[0] <= upper[0]
    sol.torques = np.full(robot.m, np.nan)  # replaced after the check: the stale residual is not used
    with pytest.raises(BackendFailure, match="no finite torque vector"):
        finish(sol, "test", problem, 0.0)


@pytest.mark.parametrize("criterion", ["energy", "min_norm", "energy_zone", "feasible_zone", "paper"])
def test_a_criterion_bound_to_a_step_is_the_criterion_built_for_it(criterion):
    """Criterion.on (the Allocator binds its criterion once and each step to that step's limits and joint
    velocities) gives what a Criterion built from the same data gives: every field, and the value, gradient
    and Hessian at torques inside the limits; nothing derived from the template's own step is carried over."""
    from dataclasses import fields as dc_fields

    from allocator.criteria import Criterion

    robot = load_robot("paper-4pcw")
    rng = np.random.default_rng(7)
    lo, up = (np.asarray(v, dtype=float) for v in robot.static_limits)
    qd0 = rng.normal(size=robot.m)
    template = Criterion(criterion, lo, up, qd0, robot.kappa_a, robot.kappa_b, delta=0.02,
                         weights=np.linspace(1, 2, robot.m), zone_weight=3.0)
    template.terms(0.5 * (lo + up))  # its cached per-step values (sign of qd) now exist: they must not carry over
    _ = template.sign_joint_velocity
    lo2, up2, qd = 0.8 * lo, 0.9 * up, rng.normal(size=robot.m)
    bound = template.on(lo2, up2, qd)
    fresh = Criterion(criterion, lo2, up2, qd, robot.kappa_a, robot.kappa_b, delta=0.02,
                      weights=np.linspace(1, 2, robot.m), zone_weight=3.0)
    for f in dc_fields(Criterion):
        x, y = getattr(bound, f.name), getattr(fresh, f.name)
        assert (np.array_equal(x, y) if isinstance(x, np.ndarray) else x == y), f.name
    np.testing.assert_array_equal(bound.sign_joint_velocity, np.sign(qd))
    tau = lo2 + (up2 - lo2) * rng.uniform(0.1, 0.9, robot.m)
    for a, b in zip(bound.terms(tau), fresh.terms(tau)):
        np.testing.assert_array_equal(a, b)


def test_row_bounds_are_kept_only_for_limits_that_cannot_change():
    """solvers.qp.Layout.fill hands out the rows' bounds kept from an earlier step only when the very same
    read-only limits come again (the robot's static limits); a step with other limits (an override, a
    writable array) gets its own, and a fill after it is right again: each against a Layout built anew."""
    import dataclasses

    from solvers.qp import Layout, layout_for

    robot = load_robot("paper-4pcw")
    alloc = Allocator(robot, "energy", "osqp")
    phi, F, qd = [0.1, 0.2, 0.3, 0.4], [20.0, -5.0, 2.0], [1.0, -0.5, 2.0, 0.1, -1.0, 0.3, 0.2, 0.0]
    static = alloc.problem(phi, F, qd)
    lower = static.lower.copy()
    lower[3] = -0.5
    override = dataclasses.replace(static, lower=lower)  # writable: not kept
    layout = layout_for(static)
    for p in (static, static, override, static, override):
        fresh = Layout(layout.m, layout.name, layout.smooth, layout.conic)
        for a, b in zip(layout.fill(p), fresh.fill(p)):
            np.testing.assert_array_equal(a, b)
    lo, up = layout.fill(override)[3:]
    assert lo[3 + 3] == -0.5 and layout.fill(static)[3][3 + 3] == robot.static_limits[0][3]
    lo[:] = 7.0  # what fill hands out is the caller's own: writing to it leaves the kept bounds alone
    np.testing.assert_array_equal(layout.fill(static)[3], fresh.fill(static)[3])


def test_large_values_within_the_bound_are_accepted_one_by_one():
    """The per-step check of the state is a sufficient test (sum of squares <= 1e12); a state whose values are
    each within 1e6 but whose squares add up beyond it is checked value by value and accepted, and a value
    over 1e6 is still refused, naming its field and index."""
    alloc = Allocator("paper-4pcw", "energy", "osqp")
    r = alloc.step([0.0] * 4, [9e5, -9e5, 9e5], [9e5] * 8)
    assert r.status == "saturated"  # far beyond the motors, but a valid request
    with pytest.raises(AllocationInputError) as e:
        alloc.step([0.0] * 4, [9e5, -9e5, 9e5], [9e5] * 7 + [1.000001e6])
    assert e.value.field == "joint_velocity[7]"


def test_the_wrench_magnitude_follows_the_wrench():
    """AllocationProblem.wrench_magnitude (max |F|, read by every step's checks) is computed with the problem,
    also when a problem is derived from another (the saturation step's reached wrench)."""
    import dataclasses

    p = Allocator("paper-4pcw").problem([0.0] * 4, [3.0, -7.5, 1.0])
    assert p.wrench_magnitude == 7.5
    assert dataclasses.replace(p, wrench=np.array([0.5, 0.25, -2.0])).wrench_magnitude == 2.0
    assert np.isnan(dataclasses.replace(p, wrench=np.array([0.5, np.nan, 1.0])).wrench_magnitude)
