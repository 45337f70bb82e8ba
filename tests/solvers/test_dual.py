"""The `dual` backend (issue 29): the three-unknown dual method against references that share no code with it.

The reference is cvxpy + Clarabel written here straight from docs/spec.md section 4 (the criteria's formulas, not
solvers/qp.py's lifting or its coefficient split); the rest are hand-derived facts (Scheme 1 is the min_norm
optimum when no limit is active; a one-joint minimiser found by a bounded scalar search; Farkas' lemma checked
by an LP; the closest wrench by scipy's bounded least squares)."""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest
from scipy.optimize import linprog, lsq_linear, minimize_scalar

from allocator import AllocationInputError, Allocator, BackendFailure, build_problem, load_robot
from allocator.interface import make_options, solve_with
from allocator.trajectory import trajectory_states
from robotgen import random_case, random_description
from solvers import dual_kernel as K
from solvers.dual_ import DualBackend, circle_arrays, joint_terms

KAPPA_ZONE = 1.0  # energy_zone's default w (docs/spec.md section 4: a documented default)


def spec_reference(robot, steering, wrench, qd, criterion: str, delta: float, failed=(),
                   accurate=True) -> tuple[np.ndarray, float]:
    """(tau, H) of docs/spec.md section 4's problem, by cvxpy + Clarabel, each term written from the spec's table."""
    C = robot.constraint_matrix(steering)
    lo, up = (np.array(v, dtype=float) for v in robot.torque_limits(qd))
    for j in failed:
        lo[j] = up[j] = 0.0
    ka, kb = robot.kappa_a, robot.kappa_b
    tau = cp.Variable(robot.m)
    aq, sg = np.abs(qd), np.sign(qd)

    def smooth_abs(x):  # |x| -> x^2/(2 delta) + delta/2 inside |x| <= delta (huber(x, d) = 2 d A_d(x))
        return cp.abs(x) if delta == 0 else cp.huber(x, delta) / (2 * delta) + delta / 2

    def smooth_pos(y):  # [y]+ -> (y + delta)^2 / (4 delta) inside, = (|y|_delta + y) / 2
        return cp.pos(y) if delta == 0 else (smooth_abs(y) + y) / 2

    free = [j for j in range(robot.m) if j not in failed]  # a result's objective is that of the free joints
    t = tau[free]
    energy = cp.sum(cp.multiply(kb[free], cp.square(t)) + cp.multiply(ka[free], smooth_abs(t))
                    + cp.multiply(aq[free], smooth_pos(cp.multiply(sg[free], t))))
    zone = sum(cp.inv_prod(cp.hstack([up[j] - tau[j], tau[j] - lo[j]]))
               for j in free) if criterion in ("feasible_zone", "energy_zone") else 0
    objective = {"energy": energy, "min_norm": cp.sum_squares(t), "feasible_zone": zone,
                 "energy_zone": energy + KAPPA_ZONE * zone}[criterion]
    cons = [C.T @ tau == wrench, tau >= lo, tau <= up] + [tau[j] == 0 for j in failed]
    prob = cp.Problem(cp.Minimize(objective), cons)
    prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
    assert prob.status in ((cp.OPTIMAL,) if accurate else (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)), prob.status
    return np.asarray(tau.value), float(prob.value)


CASES = [("energy", 0.01), ("energy", 0.0), ("min_norm", 0.01), ("feasible_zone", 0.01), ("energy_zone", 0.01),
         ("energy_zone", 0.0)]


@pytest.mark.parametrize("criterion,delta", CASES)
def test_dual_meets_the_spec_reference_on_random_robots(criterion, delta):
    """On random robots (2-8 casters), states and a failed motor now and then, the dual backend's torques are
    the spec's reference optimum (1e-6 N m, 1e-4 for the barriers; objective 1e-7 relative and never above
    it), whenever the reference finds one."""
    rng = np.random.default_rng(29)
    worst = 0.0
    for seed in range(8):
        robot = load_robot(random_description(rng))
        steering, wrench, qd = random_case(seed, robot, scale=1.0)
        failed = (int(rng.integers(robot.m)),) if seed % 3 == 2 else ()
        r = Allocator(robot, criterion, "dual", delta=delta, failed_joints=failed).step(steering, wrench, qd)
        if r.status != "optimal":
            continue
        tau_ref, h_ref = spec_reference(robot, steering, wrench, qd, criterion, delta, failed)
        worst = max(worst, float(np.abs(r.torques - tau_ref).max()))
        assert r.objective == pytest.approx(h_ref, rel=1e-7, abs=1e-9)
        assert r.objective <= h_ref + 1e-9 * (1 + abs(h_ref))  # the optimum, not merely close to it
    # the barriers are flat along some directions, where Clarabel's gap tolerance leaves ~1e-5 N m (docs/solvers.md);
    # the objective test above is the sharper one there
    assert worst <= (1e-4 if "zone" in criterion else 1e-6)


def test_min_norm_without_active_limits_is_scheme_1():
    """min_norm with unit weights and no limit active is tau = C (C^T C)^-1 F (Eq. 28), hand-derived."""
    robot = load_robot("paper-4pcw")
    alloc = Allocator(robot, "min_norm", "dual")
    rng = np.random.default_rng(1)
    for _ in range(20):
        phi, F = rng.uniform(-3, 3, 4), rng.normal(size=3) * [5, 5, 1]
        C = robot.constraint_matrix(phi)
        expected = C @ np.linalg.solve(C.T @ C, F)
        r = alloc.step(phi, F)
        assert r.status == "optimal" and np.abs(expected).max() < 4.0
        np.testing.assert_allclose(r.torques, expected, atol=1e-10)


@pytest.mark.parametrize("zw,delta", [(0.0, 0.0), (0.0, 0.05), (1.0, 0.0), (1.0, 0.05), (0.3, 0.01)])
def test_joint_response_is_the_one_joint_minimiser(zw, delta):
    """tau_j(y) minimises h_j(tau) - y tau over the box: checked against a bounded scalar search of the same
    function written from docs/spec.md section 4 (|.|_delta and [.]+ smoothed), across prices through the kinks."""
    kb, ka, qd, lo, up = 2.31, 3.39, -1.7, -4.0, 3.0

    def h(t):
        a = abs(t) if delta == 0 or abs(t) > delta else t * t / (2 * delta) + delta / 2
        y = np.sign(qd) * t
        pos = max(y, 0.0) if delta == 0 or abs(y) > delta else (y + delta) ** 2 / (4 * delta)
        z = zw / ((up - t) * (t - lo)) if zw else 0.0
        return kb * t * t + ka * a + abs(qd) * pos + z

    q, c, lin = kb, ka + abs(qd) / 2, qd / 2
    for y in np.linspace(-40, 40, 81):
        t, _ = K.joint_response(y, q, c, lin, lo, up, zw, delta, 0.0)
        eps = 1e-9
        best = minimize_scalar(lambda s: h(s) - y * s, bounds=(lo + eps, up - eps), method="bounded",
                               options={"xatol": 1e-12})
        assert h(t) - y * t <= best.fun + 1e-9, (y, t, best.x)
        assert lo <= t <= up


def test_joint_response_derivative_is_the_finite_difference():
    """d tau / d y as the kernel reports it equals the central difference of tau(y), away from the kinks."""
    for zw, delta in [(0.0, 0.05), (1.0, 0.05), (1.0, 0.0)]:
        for y in (-7.3, -2.1, 0.9, 3.3, 11.0):
            t, d = K.joint_response(y, 2.31, 3.9, 0.4, -4.0, 3.0, zw, delta, 0.0)
            h = 1e-6
            fd = (K.joint_response(y + h, 2.31, 3.9, 0.4, -4.0, 3.0, zw, delta, t)[0]
                  - K.joint_response(y - h, 2.31, 3.9, 0.4, -4.0, 3.0, zw, delta, t)[0]) / (2 * h)
            assert d == pytest.approx(fd, rel=1e-5, abs=1e-9), (zw, delta, y)


def test_a_wrench_beyond_reach_ends_with_a_farkas_certificate_and_the_closest_wrench():
    """Beyond reach the backend returns a direction v with F^T v > max over the box of (C v)^T tau (checked by
    an LP here), and the result is saturated at the closest wrench (scipy's bounded least squares)."""
    robot = load_robot("paper-4pcw")
    phi, F = np.array([0.1, 0.7, -0.4, 2.0]), np.array([900.0, -350.0, 60.0])
    problem = build_problem(robot, phi, F, None, "energy")
    sol = DualBackend().solve(problem)
    assert sol.status == "infeasible"
    v = sol.info["certificate"]
    C, lo, up = problem.C, problem.lower, problem.upper
    best = linprog(-(C @ v), bounds=list(zip(lo, up)), method="highs")  # max (C v)^T tau over the box
    assert F @ v > -best.fun + 1e-6 * abs(F @ v)
    r = Allocator(robot, "energy", "dual").step(phi, F)
    lsq = lsq_linear(C.T, F, bounds=(lo, up), tol=1e-12)
    assert r.status == "saturated"
    np.testing.assert_allclose(r.unallocated_wrench, F - C.T @ lsq.x, atol=1e-6)
    assert np.all(r.torques >= lo - 1e-12) and np.all(r.torques <= up + 1e-12)


@pytest.mark.parametrize("criterion", ["energy", "min_norm", "energy_zone"])
def test_just_beyond_reach_the_farkas_test_still_ends_the_ascent(criterion):
    """The Farkas test runs only after a step that did not halve the residual (docs/solvers.md, "Infeasibility"):
    at (1 + eps) times the reach along random directions (the reach found by an LP: max alpha with C^T tau =
    alpha F inside the box), eps from 1e-2 down to 1e-6, cold and warm, the dual still ends `infeasible` with a
    direction the LP confirms, well before its iteration cap; at (1 - 1e-3) of the reach it ends optimal."""
    robot = load_robot("paper-4pcw")
    rng = np.random.default_rng(29)
    backend = DualBackend()
    for _ in range(6):
        phi = rng.uniform(-np.pi, np.pi, robot.n)
        direction = rng.normal(size=3) * np.array([300.0, 300.0, 100.0])
        C = robot.constraint_matrix(phi)
        lo, up = (np.asarray(v, dtype=float) for v in robot.torque_limits(None))
        m = robot.m  # max alpha over (tau, alpha): C^T tau - alpha F = 0, lo <= tau <= up
        lp = linprog(np.r_[np.zeros(m), -1.0], A_eq=np.c_[C.T, -direction], b_eq=np.zeros(3),
                     bounds=list(zip(lo, up)) + [(0, None)], method="highs")
        reach = -lp.fun
        for eps in (1e-2, 1e-4, 1e-6):
            F = (1.0 + eps) * reach * direction
            problem = build_problem(robot, phi, F, None, criterion)
            for start in ("cold", "warm"):
                if start == "cold":
                    backend.reset()
                sol = backend.solve(problem)
                assert sol.status == "infeasible", (eps, start, sol.status, sol.message)
                assert sol.iterations < 60
                v = sol.info["certificate"]
                best = linprog(-(C @ v), bounds=list(zip(lo, up)), method="highs")
                assert F @ v > -best.fun, (eps, start)
        backend.reset()
        inside = backend.solve(build_problem(robot, phi, (1.0 - 1e-3) * reach * direction, None, criterion))
        assert inside.status == "optimal"


def test_warm_started_steps_answer_as_cold_ones_with_fewer_newton_steps():
    """Along the paper trajectory each step starts from the previous multiplier: the torques equal a reset
    backend's (1e-9 N m) and the warm steps need fewer Newton steps
    (a cold start's first step, the all-free model's, counts as one)."""
    robot = load_robot("paper-4pcw")
    states = trajectory_states(robot, duration=10.0)
    warm, cold = Allocator(robot, "energy", "dual"), Allocator(robot, "energy", "dual")
    warm_its = cold_its = 0
    for k in range(len(states.steering)):
        args = (states.steering[k], states.wrench[k], states.joint_velocity[k])
        a = warm.step(*args)
        cold.reset()
        b = cold.step(*args)
        np.testing.assert_allclose(a.torques, b.torques, atol=1e-9)
        warm_its += a.iterations
        cold_its += b.iterations
    assert warm_its < cold_its


def test_the_compiled_kernel_is_the_python_one():
    """The compiled kernel and its Python source give the same torques (to rounding) on random problems."""
    rng = np.random.default_rng(3)
    robot = load_robot(random_description(rng, 6))
    for seed, (crit, delta) in enumerate(CASES):
        steering, wrench, qd = random_case(seed, robot, scale=1.0)
        p = build_problem(robot, steering, wrench, qd, crit, options=make_options(delta=delta))
        q, c, lin, zw = joint_terms(p.criterion)
        out = []
        for fn in (K.dual_solve, K.dual_solve.py_func):
            lam, tau, cert = np.zeros(3), 0.5 * (p.lower + p.upper), np.zeros(3)
            o, _, _ = fn(p.C, p.wrench, q, c, lin, p.lower, p.upper, zw, delta, *circle_arrays(p), lam, False, tau,
                         100, 5e-13, cert)
            out.append((o, tau))
        assert out[0][0] == out[1][0]
        np.testing.assert_allclose(out[0][1], out[1][1], atol=1e-10)


def test_a_joint_without_curvature_is_refused_with_a_clear_message():
    """kappa_b = 0 at delta = 0 leaves a joint's torque set-valued in the dual: a BackendFailure that says so."""
    desc = random_description(np.random.default_rng(5), 3)
    desc["energy"] = {"rolling_kappa_b": 0.0}
    robot = load_robot(desc)
    steering, wrench, qd = random_case(0, robot, scale=0.2)
    problem = build_problem(robot, steering, wrench, qd, "energy", options=make_options(delta=0))
    with pytest.raises(BackendFailure, match="strictly convex"):  # the backend itself, without the recovery
        solve_with(DualBackend(), "dual", problem)
    # through the Allocator, the recovery of issue 26 answers it by a fallback and says so
    r = Allocator(robot, "energy", "dual", delta=0).step(steering, wrench, qd)
    assert "strictly convex" in r.message and "answered by" in r.message


def test_paper_is_refused_by_name():
    with pytest.raises(AllocationInputError, match="non-convex"):
        Allocator("paper-4pcw", "paper", "dual")


def test_a_barrier_optimum_in_a_sliver_of_the_box_is_found():
    """feasible_zone at 0.999 of the reach on a 2-caster robot (the agreement corpus' random#0): the dual ascent
    crawls there (tau_j - l_j ~ y_j^(-1/2)) and the primal null-space Newton finishes; the answer is the spec's
    reference optimum (regression: this was a BackendFailure at the iteration cap)."""
    from studies.agreement import corpus

    case = next(c for c in corpus() if c.label == "random#0 n=2 frac=0.999")
    r = Allocator(case.robot, "feasible_zone", "dual").step(case.steering, case.wrench, case.joint_velocity)
    qd = np.zeros(case.robot.m) if case.joint_velocity is None else np.asarray(case.joint_velocity)
    # (Clarabel reports its answer in this sliver as inaccurate: its objective bounds ours, its torques ~1e-3)
    tau_ref, h_ref = spec_reference(case.robot, case.steering, case.wrench, qd, "feasible_zone", 0.01,
                                    accurate=False)
    assert r.status == "optimal" and r.wrench_residual <= 1e-9
    assert r.objective <= h_ref * (1 + 1e-7)
    np.testing.assert_allclose(r.torques, tau_ref, atol=1e-3)
