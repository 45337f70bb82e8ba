"""The certificate under friction circles and their polygons (allocator/contact_certificate.py, issue 26), checked
against routes that share no code with it: a conic program (cvxpy + Clarabel) and scipy's LP for the wheels'
linear minima, the outside reference (studies/reference.py) for the bound and for what is certified."""

from __future__ import annotations

import dataclasses

import cvxpy as cp
import numpy as np
import pytest
from scipy.optimize import linprog

from allocator import AllocatorError, build_problem, load_robot, make_options
from allocator.backends import backend_spec
from allocator.certificate import certificate_tolerance
from allocator.contact_certificate import contact_gap_bound, wheel_linear_minimum
from allocator.interface import run, solve_with
from allocator.problem import Solution
from allocator.traction import polygon_normals
from studies import reference as R
from studies.fuzz_circle import make_circle_case
from studies.fuzz_reference import judge, reference_line, run_line, step_of


def _random_wheel(rng):
    lever = rng.uniform(5.0, 40.0, 2)  # (1 / r, 1 / b)
    beta = rng.uniform(0.5, 60.0)
    up = rng.uniform(-0.5, 1.5, 2) * beta / lever
    lo = up - rng.uniform(0.01, 2.0, 2) * beta / lever
    return np.column_stack([lo, up]), lever, beta


@pytest.mark.parametrize("polygon", [0, 8, 16])
def test_a_wheels_linear_minimum_is_the_conic_or_linear_programs(polygon):
    """min s^T x over box x circle (a second-order cone program, Clarabel) or box x polygon (scipy's HiGHS LP), for
    random wheels with the box crossing, inside or around the circle."""
    rng = np.random.default_rng([26, polygon])
    checked = 0
    for _ in range(60):
        box, lever, beta = _random_wheel(rng)
        s = rng.normal(size=2) * rng.uniform(0.1, 100.0)
        ours = wheel_linear_minimum(s, box, lever, beta, polygon)
        if polygon:
            normals, apothem = polygon_normals(polygon)
            lp = linprog(s, A_ub=normals * lever, b_ub=np.full(polygon, apothem * beta), bounds=list(map(tuple, box)),
                         method="highs")
            if lp.status == 2:  # empty
                assert ours == np.inf
                continue
            truth = float(lp.fun)
        else:
            x = cp.Variable(2)
            inside = [x >= box[:, 0], x <= box[:, 1], cp.norm(cp.multiply(lever, x)) <= beta]
            prob = cp.Problem(cp.Minimize(s @ x), inside)
            prob.solve(solver=cp.CLARABEL)
            if prob.status == "infeasible":
                assert ours == np.inf
                continue
            truth = float(prob.value)
        scale = float(np.abs(s) @ np.abs(box).max(axis=1))
        # never above the true minimum (the bound's validity), and tight
        assert ours <= truth + 1e-8 * scale and ours >= truth - 1e-6 * scale, (ours, truth)
        checked += 1
    assert checked >= 30


def _circle_problem(seed):
    case = make_circle_case(seed)
    robot = load_robot(case.robot)
    problem = build_problem(robot, case.steering, case.wrench, case.joint_velocity, case.criterion,
                            limits=(case.lower, case.upper), failed_joints=case.failed_joints or None,
                            options=make_options(delta=case.delta))
    return case, problem


def _points_in_the_circles(problem, rng, count):
    """Random torques within the limits and the circles (not meeting the wrench: the bound charges r)."""
    contact = problem.contact
    out = []
    for _ in range(count):
        tau = rng.uniform(problem.lower, problem.upper)
        f = contact.forces(tau)
        over = np.hypot(f[:, 0], f[:, 1]) / contact.bound
        for k in np.flatnonzero(over > 1.0):
            for side in range(2):
                j = contact.joints[k, side]
                if j >= 0:
                    tau[j] *= 0.999 / over[k]
        out.append(tau)
    return out


def test_the_bound_is_never_below_the_distance_to_the_reference_optimum():
    """For any torques within the limits and the circles, the bound is at least H(tau) - H* (H* the outside
    reference's optimum, less its resolution): at the reference's own answer moved along the statics' null space
    (meeting the wrench) and at random points (missing it, the residual charged by -lam^T r)."""
    rng = np.random.default_rng(2026)
    checked = 0
    for seed in range(0, 60, 3):
        case, problem = _circle_problem(seed)
        ref = reference_line(case, "circle")
        if not ref["reachable"] or problem.contact is None:
            continue
        step = step_of(case)
        crit, C, F = problem.criterion, problem.C, problem.wrench
        t_ref = np.clip(np.array(ref["torques"]), problem.lower, problem.upper)
        Z = np.linalg.svd(C.T)[2][3:].T
        candidates = _points_in_the_circles(problem, rng, 4)
        for size in (1e-6, 1e-3, 1e-1):
            moved = t_ref + size * (Z @ rng.normal(size=Z.shape[1]))
            moved = np.clip(moved, problem.lower, problem.upper)
            candidates += _points_in_the_circles(dataclasses.replace(problem, lower=moved, upper=moved), rng, 1)
        for tau in candidates:
            h = R.objective(step, tau)
            if not np.isfinite(h):
                continue
            bound = contact_gap_bound(crit, C, problem.lower, problem.upper, tau, F - C.T @ tau, problem.contact)
            gap = h - ref["objective"] - ref["resolution"] - 1e-9 * (1 + abs(h))
            assert bound >= gap, (seed, bound, gap)
            checked += 1
    assert checked >= 40


# circle corpus seeds not at the edge of the reach (the classes random, lifted, failed and tight, every
# configuration of CIRCLE_CONFIGS)
CERTIFIED_SEEDS = tuple(s for s in range(60) if s % 5 != 3)[:28]


@pytest.mark.parametrize("backend", ["dual", "clarabel"])
def test_optimal_answers_under_circles_are_certified(backend):
    """An exact circle backend's optimal answers are certified (before this, no answer under circles was: the
    certificate ignored the circles) and every certified answer is within the certificate's tolerance of the
    outside reference."""
    certified = 0
    for seed in CERTIFIED_SEEDS:
        case = make_circle_case(seed)
        ref = reference_line(case, "circle")
        line = run_line(case, backend, None, "circle")
        assert judge(case, step_of(case), ref, line) == [], (seed, line.get("message"))
        if line["outcome"] != "optimal":
            continue
        _, problem = _circle_problem(seed)
        r = solve_with(backend_spec(backend).create(), backend, problem)
        if r.certified:
            certified += 1
            assert r.converged and r.optimality_gap <= certificate_tolerance(r.objective)
    assert certified >= 0.8 * len(CERTIFIED_SEEDS), certified


class _Detour:
    """A backend whose answers are moved along the statics' null space, within the limits and the circles: an
    answer on the wrench, inside every constraint, and well above the optimum."""

    def __init__(self, inner, size):
        self.inner, self.size = inner, size

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def solve(self, problem):
        sol = self.inner.solve(problem)
        Z = np.linalg.svd(problem.C.T)[2][3:].T
        tau = np.asarray(sol.torques, dtype=float)
        for t in (self.size, 0.5 * self.size, 0.1 * self.size, 0.01 * self.size):
            moved = tau + t * Z[:, 0] * np.max(problem.upper - problem.lower)
            f = problem.contact.forces(moved)
            if (moved >= problem.lower).all() and (moved <= problem.upper).all() \
                    and (np.hypot(f[:, 0], f[:, 1]) <= problem.contact.bound).all():
                return Solution(moved, sol.status, sol.iterations)
        return Solution(tau + 0.0, sol.status, sol.iterations)


def _detoured_case():
    for seed in CERTIFIED_SEEDS:
        try:
            case, problem = _circle_problem(seed)
        except AllocatorError:
            continue
        if case.criterion != "min_norm":
            continue
        ref = reference_line(case, "circle")
        solver = _Detour(backend_spec("dual").create(), 0.05)
        r = solve_with(solver, "dual", problem)
        if r.status == "optimal" and R.objective(step_of(case), r.torques) > ref["objective"] * (1 + 1e-3):
            return problem, solver, ref
    raise AssertionError("no case where the detour leaves the optimum")


def test_an_answer_above_the_optimum_under_circles_is_refused_and_recovered():
    """An answer within every constraint but above the optimum is not certified and says so (converged = False;
    before this it came back converged and uncertified with no message), and `run` recovers it from a fallback
    that solves the circles exactly, certified, within the reference."""
    problem, solver, ref = _detoured_case()
    r = solve_with(solver, "dual", problem)
    assert not r.certified and not r.converged and "not certified optimal" in r.message
    fixed = run(solver, "dual", problem)
    assert fixed.certified and fixed.converged and "answered by clarabel" in fixed.message, fixed.message
    assert fixed.traction_model == "circle"
    assert fixed.objective <= ref["objective"] + certificate_tolerance(ref["objective"]) + ref["resolution"]


def test_a_polygon_answer_does_not_stand_in_for_the_circles():
    """A fallback answering with the inscribed polygon (osqp) is not taken as the certified answer of an exact
    circle backend: the polygons' optimum (or reach) is not the circles'."""
    from allocator.postprocess import _same_traction

    problem, solver, _ = _detoured_case()
    exact = solve_with(solver, "dual", problem)
    polygon = solve_with(backend_spec("osqp").create(), "osqp", problem)
    assert polygon.traction_model == "polygon" and exact.traction_model == "circle"
    assert not _same_traction(exact, polygon) and _same_traction(polygon, polygon) and _same_traction(polygon, exact)
    assert not _same_traction(None, polygon)


def test_the_reference_counts_its_own_excess_beyond_a_circle():
    """Circle corpus seed 148 (energy_zone, delta 0, at 1 - 1e-6 of the circles' reach): the reference's conic
    answer lies 1.4e-9 (relative) beyond wheel 0's circle, where the circle's multiplier is ~2e4, which buys
    ~1e-3 of H: the fuzz counted the certified dual and clarabel answers 5.5e-6 and 4.5e-6 (relative) above it as
    false optimal. The reference's resolution now includes nu_i times its excess, and both answers pass."""
    case = make_circle_case(148)
    step = step_of(case)
    ref = R.solve(step)
    assert R.circle_excess(step, ref.torques) > 0.0
    lam, nu = R.multipliers(step, ref.torques)
    assert nu.max() > 1e3
    assert R.resolution(step, ref.torques, lam, nu) > 10 * R.resolution(step, ref.torques, lam)
    line_ref = reference_line(case, "circle")
    for backend in ("dual", "clarabel"):
        line = run_line(case, backend, None, "circle")
        assert line["outcome"] == "optimal"
        assert judge(case, step, line_ref, line) == [], backend


# verdicts of the fuzz's judge that are not defects: by design (polygons), said so, or not applicable
ALLOWED = {"polygon_above", "polygon_saturated", "at_tolerance", "unconverged", "unsupported"}


def test_ci_sample_of_the_circle_corpus_against_the_reference():
    """A seeded sample of every class of the circle corpus (studies/fuzz_circle.py, the edge of the circles'
    reach included) through an exact conic backend, the dual, the null-space Newton method and a polygon QP
    backend, judged by the fuzz's judge against the outside reference: no false optimal (the certificate now
    acts under circles), no false saturation, no failure, nothing outside the limits or the circles."""
    seen = set()
    for seed in range(25):
        case = make_circle_case(seed)
        ref, step = reference_line(case, "circle"), step_of(case)
        for backend in ("dual", "clarabel", "newton", "daqp"):
            line = run_line(case, backend, None, "circle")
            verdicts = set(judge(case, step, ref, line))
            assert verdicts <= ALLOWED, (seed, case.kind, backend, verdicts, line.get("message") or line.get("detail"))
            seen.add(case.kind)
    assert len(seen) == 5


def test_a_polygons_saturation_does_not_stand_in_for_an_optimal_answer():
    """Circle corpus seed 633 (energy, at 1 - 1e-6 of the circles' reach, which the reference reaches): dual stalls,
    clarabel's answer is uncertified and no exact fallback certifies one; the best uncertified answer is
    clarabel's `optimal` one (converged = False, said so), not osqp's saturation on the inscribed polygons,
    which the fuzz counted as a false saturation of dual, clarabel and newton (its objective is lower because it
    misses the wrench)."""
    case = make_circle_case(633)
    ref, step = reference_line(case, "circle"), step_of(case)
    assert ref["reachable"]
    for backend in ("dual", "clarabel"):
        line = run_line(case, backend, None, "circle")
        assert line["outcome"] == "optimal" and not line["converged"], line.get("message")
        assert judge(case, step, ref, line) == ["unconverged"]
