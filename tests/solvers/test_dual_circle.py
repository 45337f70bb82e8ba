"""The `dual` backend under friction circles (issue 29): each wheel's two-dimensional response and the whole
allocation against references that share no code with solvers/dual_kernel.py: cvxpy + Clarabel on the wheel's own
problem (box and circle), central differences for the 2 x 2 Jacobian block, a second-order cone program for the
support function and the Farkas certificate, and studies/reference.py (the spec's criteria in cvxpy, the circles
as cones) on random circle-traction robots with lifted wheels, failed motors and wrenches at the edge of reach."""

from __future__ import annotations

import warnings

import cvxpy as cp
import numpy as np
import pytest

from allocator import Allocator, build_problem, load_robot
from allocator.interface import make_options
from solvers import dual_kernel as K
from solvers.dual_ import DualBackend, circle_arrays, joint_terms
from studies import reference as R
from studies.fuzz_circle import CIRCLE_CLASSES, circle_reach, make_circle_case
from studies.fuzz_reference import run_line

# wrenches at 1 -+ 1e-6 of the circles' reach: within the wrench tolerance of it, where "optimal" and "saturated"
# are both right and the shared saturation step's closest wrench (SLSQP) decides (docs/solvers.md, measured)
AT_THE_TOLERANCE = ("x0.999999 of the reach", "x1.000001 of the reach")
KERNELS = [pytest.param(K.wheel_response, id="compiled"), pytest.param(K.wheel_response.py_func, id="python")]


def _wheel(rng, zw):
    """A random wheel: two joints' terms (q, c, lin), boxes around 0, levers, a circle that cuts the box."""
    q = rng.uniform(0.05, 2.0, 2)
    c = rng.uniform(0.0, 1.5, 2) if rng.uniform() < 0.7 else np.zeros(2)
    lin = rng.normal(0, 0.5, 2)
    lo, up = -rng.uniform(0.2, 3.0, 2), rng.uniform(0.2, 3.0, 2)
    s = 1.0 / rng.uniform(0.02, 0.12, 2)
    beta = float(rng.uniform(0.2, 1.2) * np.hypot(*(s * np.maximum(-lo, up))) * 0.6)
    return q, c, lin, lo, up, s, beta, zw


def _wheel_reference(y, q, c, lin, lo, up, s, beta, zw, delta):
    """argmin over box and circle of sum_j q tau^2 + c A_delta(tau) + lin tau + zw / ((u - tau)(tau - l)) - y tau,
    written from the kernel's docstring formula in cvxpy (huber(x, d) = 2 d A_d(x)), solved by Clarabel."""
    t = cp.Variable(2)
    env = cp.abs(t) if delta == 0 else cp.huber(t, delta) / (2 * delta)
    h = cp.sum(cp.multiply(q, cp.square(t)) + cp.multiply(c, env) + cp.multiply(lin - y, t))
    if zw > 0:
        h = h + zw * cp.sum(cp.multiply(1.0 / (up - lo), cp.inv_pos(up - t) + cp.inv_pos(t - lo)))
    cp.Problem(cp.Minimize(h), [t >= lo, t <= up, cp.norm(cp.multiply(s, t), 2) <= beta]).solve(
        solver="CLARABEL", tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
    return np.asarray(t.value)


def _response(fn, y, q, c, lin, lo, up, s, beta, zw, delta):
    guess = 0.5 * (lo + up)
    return fn(y[0], y[1], 0, 1, q, c, lin, lo, up, zw, delta, s[0], s[1], beta, guess)


@pytest.mark.parametrize("fn", KERNELS)
@pytest.mark.parametrize("zw,delta", [(0.0, 0.01), (0.0, 0.0), (1.0, 0.01), (0.5, 0.0)])
def test_a_wheels_response_is_the_minimiser_over_box_and_circle(fn, zw, delta):
    """wheel_response (the secular equation in the circle's multiplier) against Clarabel on the wheel's own
    two-variable problem; the answer is never outside the circle or the box."""
    rng = np.random.default_rng(11 + int(10 * zw) + int(100 * delta))
    active = 0
    for _ in range(25):
        q, c, lin, lo, up, s, beta, zw = _wheel(rng, zw)
        y = rng.normal(0, 3.0, 2) * rng.choice([0.3, 1.0, 5.0])
        ta, tb, *_ = _response(fn, y, q, c, lin, lo, up, s, beta, zw, delta)
        ref = _wheel_reference(y, q, c, lin, lo, up, s, beta, zw, delta)
        np.testing.assert_allclose([ta, tb], ref, atol=2e-6 * (1 + np.abs(ref).max()))
        assert np.hypot(s[0] * ta, s[1] * tb) <= beta
        assert lo[0] <= ta <= up[0] and lo[1] <= tb <= up[1]
        active += np.hypot(s[0] * ref[0], s[1] * ref[1]) > beta * (1 - 1e-6)
    assert active >= 5  # the circle binds in a good share of the cases


def test_the_jacobian_block_is_the_derivative_of_the_response():
    """(D_aa, D_ab, D_bb) of wheel_response against central differences of its torques in (y_a, y_b), where the
    circle binds with both joints free, with one joint on its limit, and where it does not bind."""
    rng = np.random.default_rng(5)
    seen = set()
    for _ in range(400):
        q, c, lin, lo, up, s, beta, zw = _wheel(rng, 0.0 if rng.uniform() < 0.5 else 0.7)
        y = rng.normal(0, 3.0, 2)
        delta = 0.01
        ta, tb, daa, dab, dbb = _response(K.wheel_response, y, q, c, lin, lo, up, s, beta, zw, delta)
        on_circle = np.hypot(s[0] * ta, s[1] * tb) > beta * (1 - 1e-9)
        clipped = np.isclose([ta, tb], lo, atol=1e-9) | np.isclose([ta, tb], up, atol=1e-9)
        kind = (bool(on_circle), int(clipped.sum()))
        if kind in seen and len(seen) >= 3:
            continue
        h = 1e-6 * (1 + np.abs(y).max())
        J = np.empty((2, 2))
        for k in range(2):
            e = np.zeros(2)
            e[k] = h
            plus = _response(K.wheel_response, y + e, q, c, lin, lo, up, s, beta, zw, delta)[:2]
            minus = _response(K.wheel_response, y - e, q, c, lin, lo, up, s, beta, zw, delta)[:2]
            J[:, k] = (np.array(plus) - np.array(minus)) / (2 * h)
        np.testing.assert_allclose([[daa, dab], [dab, dbb]], J, atol=1e-5 * (1 + np.abs(J).max()))
        seen.add(kind)
    assert {(True, 0), (True, 1), (False, 0)} <= seen


def test_the_support_function_of_box_and_circle_is_the_cone_programs_maximum():
    """wheel_support (the Farkas test's sigma) against max y^T tau over the box and the circle by Clarabel."""
    rng = np.random.default_rng(8)
    for _ in range(40):
        q, c, lin, lo, up, s, beta, zw = _wheel(rng, 0.0)
        y = rng.normal(size=2)
        t = cp.Variable(2)
        prob = cp.Problem(cp.Maximize(y @ t), [t >= lo, t <= up, cp.norm(cp.multiply(s, t), 2) <= beta])
        prob.solve(solver="CLARABEL")
        got = K.wheel_support(y[0], y[1], lo[0], up[0], lo[1], up[1], s[0], s[1], beta)
        assert got == pytest.approx(prob.value, rel=1e-7, abs=1e-9)


def _circle_step(case, robot):
    """The reference's data for a circle case: C, the limits within the circles' box (Eq. 33 with mu N: the
    limits the barrier criteria are taken on), failed joints at 0, one cone per wheel with the step's loads."""
    lo, up = np.array(case.lower), np.array(case.upper)
    lo[case.failed_joints] = up[case.failed_joints] = 0.0
    N = robot.normal_forces(None, case.wrench, case.steering)[0]
    mu = case.robot["traction"]["mu"]
    wheels = case.robot["wheels"]
    reach = mu * np.repeat(N, 2) * np.ravel([[w["radius"], w["offset"]] for w in wheels])
    lo, up = np.maximum(lo, -reach), np.minimum(up, reach)
    circles = tuple((2 * i, 2 * i + 1, w["radius"], w["offset"], mu * N[i]) for i, w in enumerate(wheels))
    return R.Step(robot.constraint_matrix(case.steering), np.array(case.wrench), lo, up,
                  np.array(case.joint_velocity), np.asarray(robot.kappa_a, float), np.asarray(robot.kappa_b, float),
                  case.criterion, case.delta, circles), N


def _against_the_reference(seeds) -> tuple[int, int]:
    """The circle corpus' cases `seeds` on dual against studies/reference.py (the test below); (cases the
    reference decides, cases with a lifted wheel)."""
    decided = lifted = 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for seed in seeds:
            case = make_circle_case(seed)
            if case.note.endswith(AT_THE_TOLERANCE):
                continue  # beyond or inside the reach by less than the wrench tolerance (docs/solvers.md)
            robot = load_robot(case.robot)
            step, N = _circle_step(case, robot)
            line = run_line(case, "dual")
            assert line["outcome"] in ("optimal", "saturated"), (seed, line)
            tau = np.array(line["torques"])
            assert R.circle_excess(step, tau) <= 1e-9, seed
            assert np.all(tau >= step.lower) and np.all(tau <= step.upper), seed
            off = np.flatnonzero(N == 0)
            assert not tau[np.r_[2 * off, 2 * off + 1].astype(int)].any() and not tau[case.failed_joints].any()
            lifted += len(off) > 0
            ref = R.solve(step)
            if ref.reachable is None:
                continue
            decided += 1
            if line["outcome"] == "optimal":
                assert ref.reachable, (seed, case.kind)
                assert np.abs(step.C.T @ tau - step.wrench).max() <= 1e-6 * (1 + np.abs(step.wrench).max())
                h = R.objective(step, tau)  # (below it: the reference's own inaccuracy, at the edge of reach)
                assert h <= ref.objective + 1e-6 * abs(ref.objective) + 1e-9, (seed, case.kind, h, ref.objective)
            else:
                assert not ref.reachable, (seed, case.kind)
    return decided, lifted


def test_random_circle_robots_agree_with_the_outside_reference():
    """The circle corpus (random 3-8 caster robots, mu 0.05-1.2, lifted wheels, failed motors, tight limits,
    wrenches at the edge of reach; every criterion, delta 0 and 0.01) on dual against studies/reference.py:
    an optimal answer meets the wrench and is within the certificate's tolerance of the reference's optimum, a
    saturated one only where the reference cannot meet the wrench; the circles never exceeded, lifted wheels
    and failed motors exactly 0."""
    decided, lifted = _against_the_reference(range(20))
    assert decided >= 15 and lifted >= 2
    assert {make_circle_case(s).kind for s in range(20)} == set(CIRCLE_CLASSES)


@pytest.mark.slow
def test_more_random_circle_robots_agree_with_the_outside_reference(slow_stride):
    seeds = range(20, 300, slow_stride)
    decided, _ = _against_the_reference(seeds)
    assert decided >= 0.89 * len(seeds)  # the reference decides 250 of the 280


@pytest.mark.parametrize("factor", [1 - 1e-3, 1 + 1e-3])
def test_wrenches_just_inside_and_just_outside_the_circles_reach(factor):
    """Along a direction, the largest wrench the limits and circles reach (a cone program): at 0.999 of it the
    dual is optimal at the reference's optimum; at 1.001 the backend itself returns a Farkas certificate v, and
    F^T v exceeds max over the box and circles of (C v)^T tau (computed here by a cone program)."""
    case = make_circle_case(3)  # a circle_edge robot: com_height 0, the loads do not move with the wrench
    robot = load_robot(case.robot)
    rng = np.random.default_rng(1)
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    C = robot.constraint_matrix(case.steering)
    lo, up = np.array(case.lower), np.array(case.upper)
    F = factor * circle_reach(C, d, lo, up, case.robot, case.robot["traction"]["mu"]) * d
    r = Allocator(robot, "energy", "dual").step(case.steering, F, case.joint_velocity)
    assert r.traction_model == "circle" and max(r.contact_utilisation) <= 1.0 + 1e-12
    problem = build_problem(robot, case.steering, F, case.joint_velocity, "energy", options=make_options())
    sol = DualBackend().solve(problem)
    step, _ = _circle_step(type(case)(**{**case.to_dict(), "wrench": F.tolist(), "criterion": "energy"}), robot)
    if factor < 1:
        ref = R.solve(step)
        assert r.status == "optimal" and sol.status == "optimal"
        assert R.objective(step, r.torques) == pytest.approx(ref.objective, rel=1e-6)
        return
    assert r.status == "saturated" and sol.status == "infeasible"
    v = sol.info["certificate"]
    t = cp.Variable(robot.m)
    cons = [t >= step.lower, t <= step.upper] + R.circle_constraints(step, t)
    support = cp.Problem(cp.Maximize((C @ v) @ t), cons)
    support.solve(solver="CLARABEL")
    assert F @ v > support.value + 1e-6 * abs(F @ v)


def test_the_compiled_kernel_is_the_python_one_under_circles():
    """dual_solve with circles: the compiled kernel and its Python source give the same outcome and torques."""
    case = make_circle_case(0)
    robot = load_robot(case.robot)
    for crit, delta in (("energy", 0.01), ("energy", 0.0), ("energy_zone", 0.01)):
        p = build_problem(robot, case.steering, case.wrench, case.joint_velocity, crit,
                          options=make_options(delta=delta))
        q, c, lin, zw = joint_terms(p.criterion)
        out = []
        for fn in (K.dual_solve, K.dual_solve.py_func):
            lam, tau, cert = np.zeros(3), 0.5 * (p.lower + p.upper), np.zeros(3)
            o, _, _ = fn(p.C, p.wrench, q, c, lin, p.lower, p.upper, zw, delta, *circle_arrays(p), lam, False, tau,
                         100, 5e-13, cert)
            out.append((o, tau))
        assert out[0][0] == out[1][0] == K.OPTIMAL
        np.testing.assert_allclose(out[0][1], out[1][1], atol=1e-10)
