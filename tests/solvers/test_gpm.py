"""The gradient projection backend (`gpm`, paper Sec. 4.2) and what it shares with `newton`.

Facts checked against independent routes: the optimum against scipy's BFGS in reduced coordinates (with a
null-space basis from scipy.linalg.null_space) and against cvxpy/Clarabel for the criteria whose optimum
sits on a limit; the saturated result against a hand derivation and against scipy's L-BFGS-B.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import null_space
from scipy.optimize import linprog, minimize

from allocator import AllocationInputError, UnknownBackendError, allocate, load_robot
from allocator.feasibility import optimality_tolerance
from allocator.interface import build_problem, make_options, solve_with
from allocator.schemes import scheme2
from robotgen import random_case, random_description
from solvers import gpm, newton

BACKENDS = ("gpm", "newton")
BARRIER = ("feasible_zone", "energy_zone", "paper")
CONVEX = ("energy", "feasible_zone", "energy_zone", "min_norm")


@pytest.fixture(scope="module")
def robot():
    return load_robot("paper-4pcw")


def stopping_tolerance(res, tol):
    """The methods' stopping tolerance at the result: tol relative to the criterion's gradient there
    (feasibility.optimality_tolerance; the criterion is the one the result's optimality measure is bound to)."""
    crit = res.optimality_measure.args[0]
    return optimality_tolerance(tol, crit.gradient(res.torques))


def check_point(robot, res, steering, wrench, tol, lower=None, upper=None, strict=False):
    """C^T tau = F to 1e-9, limits hold exactly (strictly for barrier criteria), optimality <= tol (relative
    to the gradient, as the methods stop)."""
    C = robot.constraint_matrix(steering)
    lo, up = (robot.torque_limits(None) if lower is None else (lower, upper))
    tau = res.torques
    assert res.status == "optimal", res.message
    assert np.max(np.abs(C.T @ tau - np.asarray(wrench))) <= 1e-9 * (1 + np.max(np.abs(wrench)))
    if strict:
        assert np.all(tau > lo) and np.all(tau < up)
    else:
        assert np.all(tau >= lo) and np.all(tau <= up)
    assert res.optimality <= stopping_tolerance(res, tol), (res.optimality, tol)
    assert isinstance(res.iterations, int) and res.iterations >= 0


def bfgs_reference(problem):
    """min H(tau_p + Z y) by BFGS, Z from scipy.linalg.null_space, tau_p from lstsq (independent route)."""
    C, F, crit = problem.C, problem.wrench, problem.criterion
    Z = null_space(C.T)
    tp = np.linalg.lstsq(C.T, F, rcond=None)[0]

    def fun(y):
        v = crit.value(tp + Z @ y)
        return v if np.isfinite(v) else 1e300

    def jac(y):
        g = crit.gradient(tp + Z @ y)
        return Z.T @ g if np.all(np.isfinite(g)) else np.zeros_like(y)

    y0 = Z.T @ (problem.lower + problem.upper) / 2  # the box centre is strictly inside for these cases
    res = minimize(fun, y0, jac=jac, method="BFGS", options={"gtol": 1e-11, "maxiter": 2000})
    return tp + Z @ res.x, res.fun


def cvxpy_energy_reference(problem):
    """The smoothed energy / weighted min-norm optimum by cvxpy + Clarabel (smooth_abs = huber/(2 delta) +
    delta/2, smooth_pos(y) = (y + smooth_abs(y))/2, as docs/spec.md section 4 defines them)."""
    import cvxpy as cp

    crit = problem.criterion
    t = cp.Variable(problem.m)
    if crit.name == "min_norm":
        obj = cp.sum(cp.multiply(crit.weights, cp.square(t)))
    else:
        d = crit.delta
        qd = crit.joint_velocity

        def sabs(x):
            return cp.huber(x, d) / (2 * d) + d / 2

        y = cp.multiply(np.sign(qd), t)
        obj = cp.sum(cp.multiply(crit.kappa_b, cp.square(t)) + cp.multiply(crit.kappa_a, sabs(t))
                     + cp.multiply(np.abs(qd), (y + sabs(y)) / 2))
    prob = cp.Problem(cp.Minimize(obj), [problem.C.T @ t == problem.wrench, t >= problem.lower,
                                         t <= problem.upper])
    prob.solve(solver="CLARABEL", tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
    assert prob.status == "optimal", prob.status
    return t.value, crit.value(np.clip(t.value, problem.lower, problem.upper))


# --- every returned point ------------------------------------------------------------------------------
@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("criterion", ("energy", "feasible_zone", "energy_zone", "paper", "min_norm"))
@pytest.mark.parametrize("start", ("all_ones", "pseudo_inverse"))
@pytest.mark.parametrize("seed", range(3))
def test_returned_point_feasible_and_optimal(robot, backend, criterion, start, seed):
    steering, wrench, qd = random_case(seed, robot)
    tol = 1e-7
    res = allocate(robot, steering, wrench, qd, criterion, backend, start=start, tolerance=tol,
                   max_iterations=20000)
    check_point(robot, res, steering, wrench, tol, strict=criterion in BARRIER)
    assert res.message == ""  # neither the iteration cap nor a stalled line search


@pytest.mark.parametrize("criterion", CONVEX + ("paper",))
@pytest.mark.parametrize("seed", range(3))
def test_gpm_and_newton_agree_with_bfgs(robot, criterion, seed):
    """Interior optima (limits wide enough): gpm, newton and an independent BFGS reach the same objective."""
    steering, wrench, qd = random_case(seed, robot)
    a = allocate(robot, steering, wrench, qd, criterion, "gpm", tolerance=1e-9, max_iterations=20000)
    b = allocate(robot, steering, wrench, qd, criterion, "newton", tolerance=1e-9)
    problem = build_problem(robot, steering, wrench, qd, criterion)
    _, ref = bfgs_reference(problem)
    for res in (a, b):
        assert abs(res.objective - ref) <= 1e-6 * abs(ref), (res.backend, res.objective, ref)
    assert abs(a.objective - b.objective) <= 1e-8 * abs(b.objective)
    if criterion != "paper":  # strictly convex: the minimiser is unique
        assert np.max(np.abs(a.torques - b.torques)) <= 1e-4


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("criterion", ("energy", "min_norm"))
@pytest.mark.parametrize("seed", range(4))
def test_optimum_on_a_limit_matches_cvxpy(robot, backend, criterion, seed):
    """Tight limits push the non-barrier optimum onto limits: the active-set variant must find it."""
    steering, wrench, qd = random_case(seed, robot, scale=1.0)
    C = robot.constraint_matrix(steering)
    peak = np.max(np.abs(np.linalg.lstsq(C.T, wrench, rcond=None)[0]))
    # the least max |tau_j| meeting the wrench (LP in [tau, s]); limits between it and the minimum-norm
    # solution's peak: feasible, but some joint must saturate ...
    m = robot.m
    lp = linprog(np.r_[np.zeros(m), 1.0],
                 A_ub=np.block([[np.eye(m), -np.ones((m, 1))], [-np.eye(m), -np.ones((m, 1))]]),
                 b_ub=np.zeros(2 * m), A_eq=np.hstack([C.T, np.zeros((3, 1))]), b_eq=wrench,
                 bounds=[(None, None)] * (m + 1), method="highs")
    bound = lp.x[-1] + 0.2 * (peak - lp.x[-1])
    lower, upper = -np.full(robot.m, bound), np.full(robot.m, bound)
    problem = build_problem(robot, steering, wrench, qd, criterion, limits=(lower, upper))
    tau_ref, ref = cvxpy_energy_reference(problem)
    res = allocate(robot, steering, wrench, qd, criterion, backend, limits=(lower, upper), tolerance=1e-9,
                   max_iterations=20000)
    check_point(robot, res, steering, wrench, 1e-9, lower, upper)
    assert np.sum((res.torques == lower) | (res.torques == upper)) >= 1  # ... and sits exactly on it
    assert abs(res.objective - ref) <= 1e-6 * abs(ref), (res.objective, ref)


# --- starting points -----------------------------------------------------------------------------------
@pytest.mark.parametrize("backend", BACKENDS)
def test_start_points_are_the_documented_ones(robot, backend):
    """With a tolerance nothing fails, the backend returns its start: Scheme 2, ones or the warm start,
    each projected onto C^T tau = F."""
    steering, wrench, qd = random_case(7, robot, scale=0.5)
    C = robot.constraint_matrix(steering)
    Z = null_space(C.T)
    tp = np.linalg.pinv(C.T) @ wrench

    def project(v):
        return tp + Z @ (Z.T @ v)

    warm = np.linspace(-1, 1, robot.m)
    expect = {"pseudo_inverse": scheme2(C, wrench, robot.lever), "all_ones": project(np.ones(robot.m)),
              "warm_start": project(warm)}
    for start, tau in expect.items():
        res = allocate(robot, steering, wrench, qd, "energy_zone", backend, start=start, warm_start=warm,
                       tolerance=1e6)
        assert res.iterations == 0
        np.testing.assert_allclose(res.torques, tau, atol=1e-12)
    auto = allocate(robot, steering, wrench, qd, "energy_zone", backend, warm_start=warm, tolerance=1e6)
    np.testing.assert_allclose(auto.torques, expect["warm_start"], atol=1e-12)
    auto = allocate(robot, steering, wrench, qd, "energy_zone", backend, tolerance=1e6)
    np.testing.assert_allclose(auto.torques, expect["pseudo_inverse"], atol=1e-12)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("criterion", ("paper", "energy_zone", "energy"))
def test_start_outside_the_limits_is_moved_inside(robot, backend, criterion):
    """Scheme 2 and a wild warm start outside the limits: a strictly feasible start is found first."""
    steering, wrench, qd = random_case(3, robot, scale=1.0)
    C = robot.constraint_matrix(steering)
    s2 = scheme2(C, wrench, robot.lever)
    bound = 0.9 * np.max(np.abs(s2))  # Scheme 2 violates these limits ...
    lower, upper = -np.full(robot.m, bound), np.full(robot.m, bound)
    for start, warm in (("pseudo_inverse", None), ("warm_start", np.full(robot.m, 50.0))):
        problem = build_problem(robot, steering, wrench, qd, criterion, limits=(lower, upper),
                                warm_start=warm, options=make_options(start=start, tolerance=1e-8))
        sol = (gpm if backend == "gpm" else newton).create().solve(problem)
        assert sol.status == "optimal"
        assert sol.info["start_found"] in ("moved", "lp")  # ... so the start had to be moved
        assert np.all(sol.torques >= lower) and np.all(sol.torques <= upper)
        res = solve_with((gpm if backend == "gpm" else newton).create(), backend, problem)
        check_point(robot, res, steering, wrench, 1e-8, lower, upper, strict=criterion != "energy")


def test_own_optimum_as_warm_start_needs_no_iteration(robot):
    steering, wrench, qd = random_case(11, robot)
    first = allocate(robot, steering, wrench, qd, "paper", "gpm", tolerance=1e-8)
    again = allocate(robot, steering, wrench, qd, "paper", "gpm", tolerance=1e-8, warm_start=first.torques)
    assert first.iterations > 0 and again.iterations == 0


@pytest.fixture(scope="module")
def trajectory_part(robot):
    from allocator.trajectory import trajectory_states

    states = trajectory_states(robot, duration=60.0)
    return states


def _chain(robot, states, steps, backend, start, tol):
    B = (gpm if backend == "gpm" else newton).create()
    its, prev, objs = [], None, []
    for k in steps:
        problem = build_problem(robot, states.steering[k], states.wrench[k], states.joint_velocity[k], "paper",
                                warm_start=prev if start == "warm_start" else None,
                                options=make_options(start=start if prev is not None else "pseudo_inverse",
                                                     tolerance=tol, max_iterations=20000))
        res = solve_with(B, backend, problem)
        assert res.status == "optimal" and res.message == ""
        its.append(res.iterations)
        objs.append(res.objective)
        prev = res.torques
    return np.array(its), np.array(objs)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("first", (250, 500))
def test_warm_start_needs_no_more_iterations_than_pseudo_inverse(robot, trajectory_part, backend, first):
    """Along (a part of) the paper trajectory the Eq. 40 warm start is at least as good on average."""
    steps = range(first, first + 25)
    warm, ow = _chain(robot, trajectory_part, steps, backend, "warm_start", 1e-6)
    pinv, op = _chain(robot, trajectory_part, steps, backend, "pseudo_inverse", 1e-6)
    assert warm[1:].mean() <= pinv[1:].mean(), (warm, pinv)
    np.testing.assert_allclose(ow, op, rtol=1e-6)


# --- saturation ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("criterion", ("energy", "paper"))
def test_saturated_hand_derived(robot, backend, criterion):
    """All wheels along +x, limits 5.3 N m: rolling torques give f_x = tau / r each, steering none, so the
    most f_x is 4 * 5.3 / 0.05 = 424 N; asking 1000 N leaves (576, 0, 0) unallocated."""
    lim = np.tile([5.3, 4.6], robot.n)
    res = allocate(robot, np.zeros(robot.n), [1000.0, 0.0, 0.0], None, criterion, backend, limits=(-lim, lim))
    assert res.status == "saturated"
    assert np.all(res.torques >= -lim) and np.all(res.torques <= lim)
    np.testing.assert_allclose(res.unallocated_wrench, [576.0, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(res.torques[0::2], 5.3, atol=1e-9)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("seed", range(4))
def test_saturated_far_beyond_limits(robot, backend, seed):
    """Random wrenches 50x beyond reach: in-limit torques, and the unallocated wrench of the box-bounded
    least squares, checked by scipy's L-BFGS-B."""
    rng = np.random.default_rng(100 + seed)
    steering = rng.uniform(-np.pi, np.pi, robot.n)
    wrench = rng.normal(size=3) * np.array([2e4, 2e4, 5e3])
    res = allocate(robot, steering, wrench, None, "energy_zone", backend)
    lo, up = robot.torque_limits(None)
    C = robot.constraint_matrix(steering)
    assert res.status == "saturated"
    assert np.all(res.torques >= lo) and np.all(res.torques <= up)
    ref = minimize(lambda t: 0.5 * np.sum((C.T @ t - wrench) ** 2), np.zeros(robot.m),
                   jac=lambda t: C @ (C.T @ t - wrench), method="L-BFGS-B", bounds=list(zip(lo, up)),
                   options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 10000})
    np.testing.assert_allclose(res.unallocated_wrench, wrench - C.T @ ref.x, rtol=1e-6, atol=1e-5)
    np.testing.assert_allclose(C.T @ res.torques + res.unallocated_wrench, wrench, atol=1e-9)


@pytest.mark.parametrize("backend", BACKENDS)
def test_backend_reports_infeasible_without_torques_outside(robot, backend):
    problem = build_problem(robot, np.zeros(robot.n), [1000.0, 0.0, 0.0], None, "paper")
    sol = (gpm if backend == "gpm" else newton).create().solve(problem)
    assert sol.status == "infeasible" and sol.torques is None


# --- bad arguments ---------------------------------------------------------------------------------------
BAD = [
    ({"steering": [0.0, 0.1, 0.2]}, "steering"),
    ({"wrench": [1.0, 2.0]}, "wrench"),
    ({"wrench": [1.0, float("nan"), 0.0]}, "wrench"),
    ({"joint_velocity": [0.0] * 7}, "joint_velocity"),
    ({"joint_velocity": [0.0] * 7 + [float("inf")]}, "joint_velocity"),
    ({"warm_start": [0.0] * 5}, "warm_start"),
    ({"warm_start": [float("nan")] * 8}, "warm_start"),
    ({"criterion": "fastest"}, "criterion"),
    ({"start": "zeros"}, "start"),
    ({"tolerance": -1.0}, "tolerance"),
    ({"tolerance": float("nan")}, "tolerance"),
    ({"max_iterations": 0}, "max_iterations"),
    ({"step_size": 0.1}, "step_size"),
    ({"start": "warm_start"}, "warm_start"),  # warm start requested but none given
]


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("change,name", BAD, ids=[f"{i}-{b[1]}" for i, b in enumerate(BAD)])
def test_bad_arguments_name_the_field(robot, backend, change, name):
    args = {"steering": [0.1, 0.2, 0.3, 0.4], "wrench": [2.0, 1.0, 0.2], "joint_velocity": None,
            "criterion": "paper", **change}
    with pytest.raises(ValueError, match=name):
        allocate(robot, backend=backend, **args)


def test_unknown_backend_lists_gpm_and_newton(robot):
    with pytest.raises(UnknownBackendError, match="gpm") as exc:
        allocate(robot, [0, 0, 0, 0], [1, 0, 0], backend="gpn")
    assert "newton" in str(exc.value) and "'gpn'" in str(exc.value)


def test_warm_start_without_vector_is_an_input_error(robot):
    with pytest.raises((AllocationInputError, ValueError)) as exc:
        allocate(robot, [0, 0, 0, 0], [1, 0, 0], backend="gpm", start="warm_start")
    assert "warm_start" in str(exc.value)


def test_iteration_cap_is_reported(robot):
    steering, wrench, qd = random_case(1, robot)
    res = allocate(robot, steering, wrench, qd, "paper", "gpm", start="all_ones", max_iterations=3,
                   tolerance=1e-12)
    assert res.iterations == 3 and "cap" in res.message
    assert np.all(res.torques > robot.torque_limits(None)[0]) and np.all(res.torques < robot.torque_limits(None)[1])


def test_problem_not_modified(robot):
    """solve() must not write into the problem's arrays (problems are reused by callers)."""
    steering, wrench, qd = random_case(2, robot)
    problem = build_problem(robot, steering, wrench, qd, "energy", limits=(-np.full(8, 0.5), np.full(8, 0.5)))
    copies = {f.name: np.copy(getattr(problem, f.name)) for f in dataclasses.fields(problem)
              if isinstance(getattr(problem, f.name), np.ndarray)}
    gpm.create().solve(problem)
    for name, arr in copies.items():
        np.testing.assert_array_equal(getattr(problem, name), arr)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10**6), criterion=st.sampled_from(["energy", "energy_zone", "paper", "min_norm"]),
       backend=st.sampled_from(BACKENDS))
def test_random_robots_any_number_of_wheels(seed, criterion, backend):
    """2 to 8 casters (null spaces of dimension 1 to 13): the returned point is feasible and optimal."""
    rng = np.random.default_rng(seed)
    robot = load_robot(random_description(rng, massless=True))
    steering = rng.uniform(-np.pi, np.pi, robot.n)
    C = robot.constraint_matrix(steering)
    wrench = C.T @ rng.uniform(-2.0, 2.0, robot.m)  # reachable within the +-5 N m limits
    qd = rng.normal(size=robot.m)
    res = allocate(robot, steering, wrench, qd, criterion, backend, tolerance=1e-7, max_iterations=50000)
    lo, up = robot.torque_limits(None)
    check_point(robot, res, steering, wrench, 1e-7, lo, up, strict=criterion in BARRIER)


@pytest.mark.parametrize("other", ("clarabel", "osqp"))
@pytest.mark.parametrize("criterion", ("energy", "energy_zone", "min_norm"))
def test_agrees_with_the_convex_backends(robot, other, criterion):
    """gpm and newton reach the convex backends' objective to 1e-6 (relative), limits active or not."""
    from allocator.backends import backend_spec

    try:
        backend_spec(other)
    except ValueError:
        pytest.skip(f"{other} not installed")
    compared, on_limit = 0, 0
    for seed in range(4):
        steering, wrench, qd = random_case(seed, robot, scale=1.0)
        limits = (-np.full(robot.m, 0.6), np.full(robot.m, 0.6)) if seed % 2 == 0 else None
        ref = allocate(robot, steering, wrench, qd, criterion, other, limits=limits)
        if ref.status != "optimal":
            continue
        compared += 1
        on_limit += bool(limits is not None and np.any(np.abs(ref.torques) >= 0.6 - 1e-6))
        for b in BACKENDS:
            res = allocate(robot, steering, wrench, qd, criterion, b, limits=limits, max_iterations=20000)
            assert res.status == "optimal"
            assert abs(res.objective - ref.objective) <= 1e-6 * abs(ref.objective), (b, seed)
    assert compared >= 3 and (criterion != "energy" or on_limit >= 1), (compared, on_limit)
