"""Scaled GPM (options.preconditioner = "diagonal", issue 18) against independent facts.

- the direction: on the face (C^T d = 0), a descent direction, and the minimiser of g.d + d^T M d / 2 on the
  face (checked by solving that KKT system directly), with the metric kept between refreshes;
- the optimum: newton's at 1e-12 and scipy BFGS in reduced coordinates for every convex criterion, from every
  start, plain and scaled alike; min_norm's closed-form weighted pseudo-inverse in one scaled iteration;
- the option: validated once (library and API), the paper's plain method still available and its first step
  the unit projected steepest descent of Eq. 39 (exact line search checked by finite differences).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.linalg import null_space
from scipy.optimize import minimize

from allocator import AllocationInputError, Allocator, allocate, load_robot
from allocator.interface import OPTION_CHECKS, build_problem, make_options, solve_with
from allocator.problem import DEFAULT_PRECONDITIONER, PRECONDITIONERS
from robotgen import random_case
from solvers import gpm, newton
from solvers.gpm import METRIC_RATIO, ScaledDirection, scaling, steepest_descent_direction

CONVEX = ("energy", "feasible_zone", "energy_zone", "min_norm")


@pytest.fixture(scope="module")
def robot():
    return load_robot("paper-4pcw")


def _basis(C):
    return null_space(C.T)


# --- the direction -------------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", range(5))
def test_scaled_direction_is_the_metric_projection_of_the_gradient(seed):
    rng = np.random.default_rng(seed)
    C = rng.normal(size=(8, 3))
    Z = _basis(C)
    g = rng.normal(size=8)
    h = np.exp(rng.uniform(-3, 5, 8))  # curvatures four decades apart
    d, k0 = ScaledDirection()(Z, g, h, Z @ (Z.T @ g))
    assert np.abs(C.T @ d).max() <= 1e-12 * np.abs(d).max()  # on C^T d = 0
    assert g @ d < 0  # descent
    # independent: min g.d + d^T M d / 2 s.t. C^T d = 0 by its KKT system [M C; C^T 0][d; l] = [-g; 0]
    K = np.block([[np.diag(h), C], [C.T, np.zeros((3, 3))]])
    ref = np.linalg.solve(K, np.concatenate([-g, np.zeros(3)]))[:8]
    np.testing.assert_allclose(d, ref, rtol=1e-9, atol=1e-12)
    # the first trial step is the minimiser of the quadratic model along d
    assert k0 == pytest.approx(-(g @ d) / (h @ (d * d)), rel=1e-12)


def test_metric_is_kept_until_a_curvature_leaves_the_band():
    rng = np.random.default_rng(3)
    C = rng.normal(size=(8, 3))
    Z = _basis(C)
    g = rng.normal(size=8)
    h = np.exp(rng.uniform(-2, 2, 8))
    r = Z @ (Z.T @ g)
    direction = ScaledDirection()
    d0, _ = direction(Z, g, h, r)
    inside = h * np.where(np.arange(8) % 2, 1.5, 1 / 1.5)  # every joint within the factor 2 band
    d1, _ = direction(Z, g, inside, r)
    np.testing.assert_allclose(d1, d0, rtol=1e-12)  # same metric, same gradient: same direction
    assert direction.refreshes == 0
    outside = h.copy()
    outside[2] *= 1.01 * METRIC_RATIO
    d2, _ = direction(Z, g, outside, r)
    assert direction.refreshes == 1
    np.testing.assert_allclose(direction.metric, outside)
    assert np.abs(d2 - d0).max() > 1e-6 * np.abs(d0).max()


def test_scaling_is_positive_and_finite_for_indefinite_curvature():
    h = np.array([-3.0, 0.0, 1e-30, 2.0, 5.0])
    D = scaling(h)
    assert np.all(D > 0) and np.all(np.isfinite(D))
    np.testing.assert_allclose(D[[0, 3, 4]], 1 / np.array([3.0, 2.0, 5.0]))
    assert D[1] == D[2] == pytest.approx(1 / (1e-8 * 5.0))


# --- the optimum ---------------------------------------------------------------------------------------------
def _solve(robot, case, criterion, backend, **opts):
    steering, wrench, qd = case
    problem = build_problem(robot, steering, wrench, qd, criterion, options=make_options(**opts))
    return problem, solve_with((gpm if backend == "gpm" else newton).create(), backend, problem)


@pytest.mark.parametrize("criterion", CONVEX)
@pytest.mark.parametrize("start", ("all_ones", "pseudo_inverse"))
@pytest.mark.parametrize("seed", range(3))
def test_scaled_and_plain_reach_newtons_optimum(robot, criterion, start, seed):
    case = random_case(seed, robot, scale=1.0 + seed)
    _, ref = _solve(robot, case, criterion, "newton", tolerance=1e-12)
    for pre in PRECONDITIONERS:
        _, res = _solve(robot, case, criterion, "gpm", start=start, preconditioner=pre, tolerance=1e-9)
        assert res.status == "optimal" and res.converged, (pre, res.message)
        assert abs(res.objective - ref.objective) <= 1e-9 * max(1.0, abs(ref.objective)), pre
        np.testing.assert_allclose(res.torques, ref.torques, atol=1e-5)


@pytest.mark.parametrize("criterion", ("energy_zone", "feasible_zone"))
def test_scaled_optimum_matches_bfgs(robot, criterion):
    """Independent route: scipy BFGS on H(tau_p + Z y), tau_p from lstsq, Z from scipy's null_space."""
    case = random_case(7, robot, scale=0.5)
    problem, res = _solve(robot, case, criterion, "gpm", preconditioner="diagonal", tolerance=1e-10)
    C, F = problem.C, problem.wrench
    Z = _basis(C)
    tp = np.linalg.lstsq(C.T, F, rcond=None)[0]
    crit = problem.criterion
    fun = lambda y: float(crit.values(tp + Z @ y).sum())  # noqa: E731
    jac = lambda y: Z.T @ crit.gradient(tp + Z @ y)  # noqa: E731
    y0 = Z.T @ (res.torques - tp)
    out = minimize(fun, y0 + 1e-3, jac=jac, method="BFGS", options={"gtol": 1e-12})
    assert res.objective <= out.fun + 1e-9 * max(1.0, abs(out.fun))
    np.testing.assert_allclose(res.torques, tp + Z @ out.x, atol=1e-5)


def test_min_norm_in_one_scaled_iteration(robot):
    """min sum w tau^2 has the constant Hessian diag(2 w): the scaled direction is exact, one line search
    lands on the closed-form weighted pseudo-inverse W^-1 C (C^T W^-1 C)^-1 F; plain needs more."""
    steering, wrench, _ = random_case(5, robot, scale=0.3)
    w = np.array([1.0, 30.0, 2.0, 0.1, 5.0, 1.0, 0.5, 10.0])
    C = robot.constraint_matrix(steering)
    exact = (C / w[:, None]) @ np.linalg.solve(C.T @ (C / w[:, None]), wrench)
    lo, up = robot.torque_limits(None)
    assert np.all(exact > lo) and np.all(exact < up)  # an interior optimum
    scaled = allocate(robot, steering, wrench, None, "min_norm", "gpm", weights=list(w), start="all_ones",
                      preconditioner="diagonal")
    plain = allocate(robot, steering, wrench, None, "min_norm", "gpm", weights=list(w), start="all_ones",
                     preconditioner="none")
    np.testing.assert_allclose(scaled.torques, exact, atol=1e-9)
    np.testing.assert_allclose(plain.torques, exact, atol=1e-7)
    assert scaled.iterations == 1
    assert plain.iterations > 1


def test_plain_first_step_is_eq39_with_an_exact_line_search(robot):
    """preconditioner='none' is the paper's method: one iteration moves along -P grad H / ||P grad H|| to the
    minimiser along that line (derivative ~ 0 by central finite differences)."""
    steering, wrench, qd = random_case(9, robot, scale=0.5)
    problem = build_problem(robot, steering, wrench, qd, "energy_zone",
                            options=make_options(start="pseudo_inverse", preconditioner="none", max_iterations=1))
    from solvers.nullspace import NullSpace, feasible_start, start_point

    ns = NullSpace(problem.C, problem.wrench)
    tau0, _ = feasible_start(problem, ns, start_point(problem, ns, "pseudo_inverse"), strict=True)
    p, g, h = problem.criterion.terms(tau0)
    Z = ns.basis
    d, _ = steepest_descent_direction(Z, g, h, Z @ (Z.T @ g))
    sol = gpm.create().solve(problem)
    assert sol.iterations == 1
    step = sol.torques - tau0
    k = float(step @ d)
    np.testing.assert_allclose(step, k * d, atol=1e-12)  # along Eq. 39's direction
    H = lambda t: float(problem.criterion.values(tau0 + t * d).sum())  # noqa: E731
    eps = 1e-6
    slope = (H(k + eps) - H(k - eps)) / (2 * eps)
    slope0 = (H(eps) - H(-eps)) / (2 * eps)
    assert slope0 < 0 and abs(slope) <= 2e-3 * abs(slope0)  # the line search's |phi'| <= 1e-3 |phi'(0)|


# --- along the trajectory ---------------------------------------------------------------------------------
@pytest.mark.parametrize("delta", (0.1, 0.01))
def test_scaled_needs_fewer_iterations_than_plain_warm_started(robot, delta):
    """A stretch of the paper trajectory, one Allocator per method stepped in order (warm start): the same
    optimum as newton (1e-9 relative) and fewer iterations than the paper's plain method."""
    from allocator.trajectory import trajectory_states

    st = trajectory_states(robot, duration=30.0)
    steps = range(150, 190)
    allocs = {name: Allocator(robot, "energy_zone", backend, delta=delta, **opts) for name, backend, opts in
              (("scaled", "gpm", {"preconditioner": "diagonal"}), ("plain", "gpm", {"preconditioner": "none"}),
               ("newton", "newton", {"tolerance": 1e-12}))}
    its = {k: [] for k in allocs}
    obj = {k: [] for k in allocs}
    for k in steps:
        for name, a in allocs.items():
            r = a.step(st.steering[k], st.wrench[k], st.joint_velocity[k])
            its[name].append(r.iterations)
            obj[name].append(r.objective)
    ref = np.array(obj["newton"])
    for name in ("scaled", "plain"):
        np.testing.assert_allclose(obj[name], ref, rtol=1e-9)
    assert np.mean(its["scaled"]) < np.mean(its["plain"])


@pytest.mark.slow
def test_bench_gpm_quick_reports_targets():
    from studies import bench_gpm

    res = bench_gpm.measure(quick=True, variants=("gpm_scaled", "newton"))
    names = {t["name"] for t in res["targets"]}
    assert "gpm_iterations_per_step" in names
    assert "gpm_max_rel_objective_gap" in names
    for t in res["targets"]:
        assert t["op"] == "<=" and isinstance(t["met"], bool) and t["value"] >= 0
        if "accurate_to_1e-6" in t:
            assert t["met"] == (t["value"] <= t["goal"] and t["accurate_to_1e-6"])
    for run in res["runs"]:
        assert run["variants"]["newton"]["max_rel_objective_gap"] <= 1e-6  # newton at 1e-8 vs at 1e-12


# --- the option ----------------------------------------------------------------------------------------------
def test_option_is_checked_once_and_names_the_field(robot):
    assert "preconditioner" in OPTION_CHECKS
    assert DEFAULT_PRECONDITIONER in PRECONDITIONERS and set(PRECONDITIONERS) == {"none", "diagonal"}
    assert make_options().preconditioner == DEFAULT_PRECONDITIONER
    for bad in ("jacobi", 1, "Diagonal"):
        with pytest.raises(AllocationInputError) as exc:
            Allocator(robot, "energy", "gpm", preconditioner=bad)
        assert exc.value.field == "options.preconditioner"


def test_api_model_takes_the_same_names():
    from pydantic import ValidationError

    from api.models import AllocationOptions

    for name in PRECONDITIONERS:
        assert AllocationOptions(preconditioner=name).preconditioner == name
    with pytest.raises(ValidationError):
        AllocationOptions(preconditioner="jacobi")


def test_problem_options_carry_the_choice(robot):
    steering, wrench, qd = random_case(4, robot)
    problem = build_problem(robot, steering, wrench, qd, "energy", options=make_options(preconditioner="none"))
    sol = gpm.create().solve(problem)
    assert sol.info["preconditioner"] == "none" and "metric_refreshes" not in sol.info
    sol = gpm.create().solve(dataclasses.replace(problem, options=make_options(preconditioner="diagonal")))
    assert sol.info["preconditioner"] == "diagonal" and sol.info["metric_refreshes"] >= 0
