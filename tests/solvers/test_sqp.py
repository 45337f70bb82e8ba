"""The SQP of the barrier criteria on QP-only solvers (allocator/sqp.py) next to the limits.

The cases are the corpus' hardest: the exact (delta = 0) energy_zone at 0.999 of the largest feasible wrench,
where the barrier's curvature reaches ~1e9. Before the subproblem was written in the step (x - x_k) and given
a scaled second form, these returned torques 1.2e-3 N m off the optimum (qpsolvers:clarabel on random#27) or
failed (proxqp on 42 of 42, daqp/quadprog/highs on random#0). The reference is Clarabel on the conic form
(three second-order cones per joint, no SQP): an independent formulation of the same criterion.
"""

from __future__ import annotations

import numpy as np
import pytest

from allocator.backends import backend_spec
from allocator.interface import build_problem, make_options
from solvers.sqp import scaled_subproblem, solve_sqp
from studies import agreement as A

HARD = {
    "random#27 n=8 frac=0.999": ("qpsolvers:clarabel", "qpsolvers:osqp", "osqp", "qpsolvers:proxqp", "daqp"),
    "random#0 n=2 frac=0.999": ("daqp", "qpsolvers:daqp", "qpsolvers:quadprog", "qpsolvers:highs", "qpsolvers:proxqp",
                                "qpsolvers:osqp"),
    "random#10 n=5 frac=0.999": ("qpsolvers:osqp", "qpsolvers:piqp"),
}


@pytest.fixture(scope="module")
def cases():
    return {c.label: c for c in A.corpus() if c.label in HARD}


def _installed(name):
    spec = backend_spec(name)
    return spec.installed


@pytest.mark.parametrize("label,backend", [(c, b) for c, bs in HARD.items() for b in bs])
def test_near_limit_exact_energy_zone_reaches_the_conic_optimum(cases, label, backend):
    if not _installed(backend):
        pytest.skip(f"{backend} not installed")
    case = cases[label]
    ref = A.run_case(backend_spec("clarabel").create(), "clarabel", case, "energy_zone", 0)
    out = A.run_case(backend_spec(backend).create(), backend, case, "energy_zone", 0)
    assert ref.status == "optimal"
    assert out.status == "optimal", out.message
    assert out.within_limits
    assert np.max(np.abs(out.torques - ref.torques)) <= A.TORQUE_TOL
    assert abs(out.objective - ref.objective) <= A.OBJECTIVE_TOL * max(1.0, abs(ref.objective))


def _first_subproblem(case):
    problem = build_problem(case.robot, case.steering, case.wrench, case.joint_velocity, "energy_zone",
                            options=make_options(delta=0))
    seen = []

    def capture(layout, Px, q, Ax, l, u, x0, time_limit=None):
        seen.append((layout, Px, q, Ax, l, u, x0))
        return None, "captured", 0

    solve_sqp(problem, capture, "test")
    return seen[0] + (problem,)


def test_the_subproblem_is_written_in_the_step(cases):
    """x_k = (tau_k, 0) is the origin of the subproblem: the zero step (t = |tau_k|) meets every row, and the
    tau block of q is the criterion's gradient at tau_k (the energy's smooth part plus the barrier's), not
    the barrier curvature times tau_k (~1e8 here)."""
    layout, Px, q, Ax, l, u, x0, problem = _first_subproblem(cases["random#0 n=2 frac=0.999"])
    m = layout.m
    tau_k = problem.lower - l[3:3 + m]  # the box rows hold l - tau_k
    assert np.all(tau_k > problem.lower) and np.all(tau_k < problem.upper)
    step = np.zeros(layout.nx)
    step[layout.i_t:layout.i_t + m] = np.abs(tau_k)
    rows = layout.A_matrix(Ax) @ step
    assert np.all(rows >= l - 1e-12) and np.all(rows <= u + 1e-12)
    assert np.max(Px[:m]) > 1e6  # the barrier's curvature next to the limits
    # q_tau = 2 kb tau_k + qd/2 + w (1/g)'(tau_k): the energy's smooth gradient plus the barrier's
    crit = problem.criterion
    zone = crit.zone_weight * crit._zone(tau_k)[1]
    expected = 2 * crit.kappa_b * tau_k + crit.joint_velocity / 2 + zone
    assert np.allclose(q[:m], expected, rtol=1e-12, atol=1e-9)


def test_scaled_subproblem_is_the_same_qp(cases):
    """For any x: objective and row values of the scaled QP at y = x / s equal the original's (rows of one
    variable divided by s_j > 0 keep their ranges' meaning)."""
    layout, Px, q, Ax, l, u, x0, _ = _first_subproblem(cases["random#0 n=2 frac=0.999"])
    (Py, qy, Ay, ly, uy, y0), sx = scaled_subproblem(layout, Px, q, Ax, l, u, x0)
    assert np.max(Py[:layout.m]) == pytest.approx(1.0)
    rng = np.random.default_rng(4)
    Ax_m, Ay_m = layout.A_matrix(Ax), layout.A_matrix(Ay)
    for _ in range(20):
        x = rng.normal(size=layout.nx)
        y = x / sx
        fx = 0.5 * np.sum(Px * x * x) + q @ x
        fy = 0.5 * np.sum(Py * y * y) + qy @ y
        assert fy == pytest.approx(fx, rel=1e-12, abs=1e-9)
        rx, ry = Ax_m @ x, Ay_m @ y
        inside_x = (rx >= l) & (rx <= u)
        inside_y = (ry >= ly) & (ry <= uy)
        assert np.array_equal(inside_x, inside_y)


def test_scaled_and_natural_subproblems_have_the_same_solution(cases):
    import qpsolvers
    layout, Px, q, Ax, l, u, x0, _ = _first_subproblem(cases["random#27 n=8 frac=0.999"])
    (Py, qy, Ay, ly, uy, _), sx = scaled_subproblem(layout, Px, q, Ax, l, u, x0)
    sols = []
    for data in ((Px, q, Ax, l, u), (Py, qy, Ay, ly, uy)):
        P, qq, G, h, Aeq, b, lb, ub = layout.qpsolvers_form(*data)
        sol = qpsolvers.solve_problem(qpsolvers.Problem(P.tocsc(), qq, G.tocsc(), h, Aeq.tocsc(), b, lb, ub),
                                      solver="clarabel", tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
        assert sol.found
        sols.append(sol.x)
    x_nat, x_scaled = sols[0], sx * sols[1]
    m = layout.m
    assert np.max(np.abs(x_nat[:m] - x_scaled[:m])) <= 1e-6
