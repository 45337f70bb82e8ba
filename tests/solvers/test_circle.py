"""Friction circles on every backend that solves them (issue 15): inside the circles, agreement, bounds."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from allocator import AllocationInputError, Allocator, allocate, installed_backends, load_robot
from allocator.feasibility import closest_wrench
from allocator.interface import build_problem
from allocator.presets import preset

EXACT = [b for b in ("clarabel", "cvxpy") if b in installed_backends()]
POLYGON = [b for b in ("osqp", "daqp", "qpsolvers:daqp", "qpsolvers:quadprog", "qpsolvers:clarabel")
           if b in installed_backends()]
MU = 0.6


def circle_robot(mu=MU, h=0.3, model="circle"):
    d = copy.deepcopy(preset("paper-4pcw"))
    d["traction"] = dict(d["traction"], model=model, mu=mu)
    if model == "box":  # Eq. 33 with the same mu
        d["traction"].update(rolling_coulomb=mu, steering_coulomb=mu, viscous=0.0)
    d["platform"] = dict(d["platform"], com_height=h)
    return load_robot(d)


def cases(seed, count=12):
    rng = np.random.default_rng(seed)
    out = []
    for k in range(count):
        phi = rng.uniform(-np.pi, np.pi, 4)
        scale = [20.0, 120.0, 250.0, 500.0][k % 4]  # inside, near, at and beyond the circles' reach
        F = rng.normal(size=3) * np.array([scale, scale, 0.2 * scale])
        qd = rng.normal(size=8) * 2.0
        out.append((phi, F, qd))
    return out


def inside(result, robot):
    """max over wheels of ||f_i|| / (mu N_i) - 1, relative (<= 1e-9 required)."""
    f = result.torques.reshape(-1, 2) / np.column_stack([robot.radius, robot.offset])
    N = result.normal_forces
    norm = np.linalg.norm(f, axis=1)
    excess = np.where(N > 0, norm - robot.mu * N, norm)
    return float(np.max(excess / (robot.mu * robot.normal_force)))


@pytest.mark.parametrize("backend", EXACT + POLYGON)
@pytest.mark.parametrize("criterion", ["energy", "min_norm"])
def test_every_solution_inside_the_circles(backend, criterion):
    r = circle_robot()
    alloc = Allocator(r, criterion, backend)
    for phi, F, qd in cases(1):
        res = alloc.step(phi, F, qd)
        assert inside(res, r) <= 1e-9
        assert np.all(res.torques >= res.lower) and np.all(res.torques <= res.upper)
        assert res.traction_model == ("circle" if backend in EXACT else "polygon")
        assert res.traction_exact == (backend in EXACT)
        f = np.linalg.norm(res.torques.reshape(-1, 2) / np.column_stack([r.radius, r.offset]), axis=1)
        loaded = res.normal_forces > 0
        np.testing.assert_allclose(res.contact_utilisation[loaded], f[loaded] / (MU * res.normal_forces[loaded]))
        assert np.all(res.contact_utilisation[~loaded] == 0) and np.all(f[~loaded] == 0)


@pytest.mark.parametrize("mode", ["least_squares", "preserve_direction"])
@pytest.mark.parametrize("backend", EXACT + POLYGON[:1])
def test_saturated_solutions_inside_the_circles(backend, mode):
    r = circle_robot()
    for phi, F, qd in cases(2, 8):
        res = allocate(r, phi, 3 * F, qd, backend=backend, saturation=mode)
        assert inside(res, r) <= 1e-9


def test_exact_backends_agree():
    if len(EXACT) < 2:
        pytest.skip("needs clarabel and cvxpy")
    r = circle_robot()
    a, b = (Allocator(r, "energy", be) for be in EXACT)
    for phi, F, qd in cases(3):
        ra, rb = a.step(phi, F, qd), b.step(phi, F, qd)
        assert ra.status == rb.status
        if ra.status == "optimal":
            assert abs(ra.objective - rb.objective) <= 1e-6 * (1 + abs(ra.objective))
            np.testing.assert_allclose(ra.torques, rb.torques, atol=1e-4)
        else:
            np.testing.assert_allclose(ra.unallocated_wrench, rb.unallocated_wrench, atol=1e-5 * (1 + np.abs(F).max()))


@pytest.mark.parametrize("backend", POLYGON)
@pytest.mark.parametrize("sides", [8, 16])
def test_polygon_within_its_bound(backend, sides):
    """E_circle(mu) <= E_polygon(mu) <= E_circle(mu cos(pi/k)): the inscribed k-gon holds the circle of
    radius cos(pi/k) mu N, so its optimum lies between the exact ones at mu and at mu cos(pi/k)."""
    if not EXACT:
        pytest.skip("needs an exact backend")
    r = circle_robot()
    r_small = circle_robot(mu=MU * np.cos(np.pi / sides))
    poly = Allocator(r, "energy", backend, polygon_sides=sides)
    exact, exact_small = Allocator(r, "energy", EXACT[0]), Allocator(r_small, "energy", EXACT[0])
    checked = 0
    for phi, F, qd in cases(4):
        # the same normal forces for both robots: give the acceleration explicitly (mu does not enter N)
        a = F[:2] / r.total_mass
        a *= min(1.0, MU * 9.81 / np.linalg.norm(a))  # what the floor can give (as the robot caps it)
        acc = np.append(a, 0.0)
        p, e, s = (x.step(phi, F, qd, acceleration=acc) for x in (poly, exact, exact_small))
        if s.status != "optimal":
            continue
        assert p.status == "optimal" and e.status == "optimal"
        tol = 1e-6 * (1 + abs(e.objective))
        assert e.objective - tol <= p.objective <= s.objective + tol
        assert p.polygon_sides == sides
        checked += 1
    assert checked >= 3


@pytest.mark.parametrize("backend", EXACT + POLYGON[:1])
def test_circle_inside_the_box_and_equal_when_the_box_answer_fits(backend):
    """The circle's set is inside Eq. 33's box with the same mu (|tau_j| <= mu N lever_j), and where the box's
    optimum already lies in every circle, the circle's optimum is the box's."""
    rb, rc = circle_robot(model="box", h=0.0), circle_robot(h=0.0)
    lo_b, up_b = rb.torque_limits()
    lo_c, up_c = rc.torque_limits()
    assert np.all(lo_c >= lo_b - 1e-12) and np.all(up_c <= up_b + 1e-12)
    rng = np.random.default_rng(5)
    for i in range(4):
        f = rng.normal(size=2)
        f *= rng.uniform(0, 1) * MU * rc.normal_force[i] / np.linalg.norm(f)
        tau = f * np.array([rc.radius[i], rc.offset[i]])
        assert np.all(np.abs(tau) <= up_b[2 * i:2 * i + 2] + 1e-12)
    same = 0
    for phi, F, qd in cases(6):
        b = allocate(rb, phi, F, qd, backend=backend)
        if b.status != "optimal":
            continue
        fb = np.linalg.norm(b.torques.reshape(-1, 2) / np.column_stack([rb.radius, rb.offset]), axis=1)
        if np.all(fb <= MU * rb.normal_force * (1 - 1e-6)):
            c = allocate(rc, phi, F, qd, backend=backend)
            assert c.status == "optimal"
            np.testing.assert_allclose(c.torques, b.torques, atol=1e-6)
            same += 1
    assert same >= 3


def test_saturation_target_is_the_socp_optimum():
    """The closest wrench under circles (SLSQP in allocator/feasibility.py) against the SOCP solved by cvxpy."""
    cp = pytest.importorskip("cvxpy")
    r = circle_robot()
    for phi, F, qd in cases(7, 8):
        p = build_problem(r, phi, 4 * F, qd)
        if p.contact.lifted:  # closest_wrench takes no fixed joints (run() takes them out first)
            continue
        tau, miss = closest_wrench(p.C, p.wrench, p.lower, p.upper, contact=p.contact)
        t = cp.Variable(r.m)
        ct = p.contact
        cons = [t >= p.lower, t <= p.upper]
        for k in range(len(ct.bound)):
            ja, jb = ct.joints[k]
            cons.append(cp.norm(cp.hstack([t[ja] * ct.inv_lever[k, 0], t[jb] * ct.inv_lever[k, 1]])) <= ct.bound[k])
        prob = cp.Problem(cp.Minimize(cp.sum_squares(p.C.T @ t - p.wrench)), cons)
        prob.solve(solver="CLARABEL")
        best = float(np.sum((p.C.T @ t.value - p.wrench) ** 2))
        got = float(miss @ miss)
        assert got <= best + 1e-6 * (1 + best)


def test_failed_motor_under_circles():
    r = circle_robot()
    res = allocate(r, [0.1, 0.2, 0.3, 0.4], [60.0, -30.0, 5.0], backend=EXACT[0] if EXACT else "osqp",
                   failed_joints=[1])
    assert res.torques[1] == 0.0
    assert inside(res, r) <= 1e-9


@pytest.mark.parametrize("backend", ["gpm", "newton"])
def test_null_space_backends_solve_circles_exactly(backend):
    """(tests/solvers/test_circle_nullspace.py has their accuracy.)"""
    res = Allocator(circle_robot(), "energy", backend).step([0.1, 0.2, 0.3, 0.4], [300.0, -100.0, 10.0])
    assert res.traction_model == "circle" and res.traction_exact


def test_polygon_sides_option_checked():
    with pytest.raises(AllocationInputError) as e:
        Allocator(circle_robot(), "energy", "osqp", polygon_sides=2)
    assert e.value.field == "options.polygon_sides"


def test_box_results_carry_no_traction_fields():
    res = allocate("paper-4pcw", [0.1, 0.2, 0.3, 0.4], [20.0, -10.0, 3.0], backend="osqp")
    assert res.normal_forces is None and res.traction_model == "box"
    assert "normal_forces" not in res.to_dict()


# --- properties under load transfer (issue 15 item 3) ------------------------------------------------------
def _same_n_box(robot_c, problem_c):
    """Eq. 33's box with the circle model's normal forces of this step, |tau_j| <= mu N_i lever_j, within the
    motors: the box a box robot would have if it knew the load transfer."""
    bound = robot_c.mu * np.repeat(problem_c.contact.normal_forces, 2) * robot_c.lever
    motor = robot_c.motor_limit
    return np.maximum(-motor, -bound), np.minimum(motor, bound)


def _loaded_cases(seed, count=10):
    """(phi, F, qd, acceleration) with load transfer, up to the point of lifting a wheel (h = 0.5 m)."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(count):
        phi, F, qd = cases(seed + 100 + k, 1)[0]
        a = rng.normal(size=2)
        a *= rng.uniform(0.5, 4.0) / np.linalg.norm(a)
        out.append((phi, 0.5 * F, qd, np.append(a, rng.normal())))
    return out


def test_circle_set_inside_the_box_with_load_transfer():
    """Under load transfer and lift-off, the problem's limits lie in Eq. 33's box with the same N, and every
    point of every circle lies in that box's traction part |tau_j| <= mu N_i lever_j (so circle & motors lies
    in box & motors: the circle's feasible set is inside the box's)."""
    r = circle_robot(h=0.5)
    rng = np.random.default_rng(11)
    lifted_seen = 0
    for phi, F, qd, acc in _loaded_cases(12):
        p = build_problem(r, phi, F, qd, acceleration=acc)
        lo_b, up_b = _same_n_box(r, p)
        assert np.all(p.lower >= lo_b - 1e-12) and np.all(p.upper <= up_b + 1e-12)
        lifted_seen += bool(p.contact.lifted)
        for i in range(r.n):
            ang = rng.uniform(0, 2 * np.pi, 50)
            f = r.mu * p.contact.normal_forces[i] * np.column_stack([np.cos(ang), np.sin(ang)])
            tau = f * np.array([r.radius[i], r.offset[i]])
            traction = r.mu * p.contact.normal_forces[i] * np.array([r.radius[i], r.offset[i]])
            assert np.all(np.abs(tau) <= traction * (1 + 1e-12) + 1e-15)
    assert lifted_seen >= 1


@pytest.mark.parametrize("backend", EXACT)
def test_circle_equals_box_with_the_same_normal_forces_when_its_answer_fits(backend):
    """With load transfer (h = 0.5 m, explicit accelerations): where the optimum in Eq. 33's box with the
    circle model's N already lies in every circle, the circle's optimum is that box optimum."""
    rc, rb = circle_robot(h=0.5), circle_robot(model="box", h=0.5)
    same = 0
    for phi, F, qd, acc in _loaded_cases(13, 16):
        p = build_problem(rc, phi, F, qd, acceleration=acc)
        box = allocate(rb, phi, F, qd, backend=backend, limits=_same_n_box(rc, p))
        if box.status != "optimal":
            continue
        f = np.linalg.norm(box.torques.reshape(-1, 2) / np.column_stack([rc.radius, rc.offset]), axis=1)
        if np.all(f <= rc.mu * p.contact.normal_forces * (1 - 1e-6)):
            c = allocate(rc, phi, F, qd, backend=backend, acceleration=acc)
            assert c.status == "optimal"
            np.testing.assert_allclose(c.torques, box.torques, atol=1e-6)
            same += 1
    assert same >= 3


@pytest.mark.parametrize("seed", range(3))
def test_no_height_gives_the_static_normal_forces_in_every_result(seed):
    """com_height = 0: whatever the wrench (and any acceleration), the results carry the static N."""
    r = circle_robot(h=0.0)
    for phi, F, qd in cases(20 + seed, 6):
        for acc in (None, [4.0, -3.0, 2.0]):
            res = allocate(r, phi, F, qd, backend=(EXACT + POLYGON)[0], acceleration=acc)
            np.testing.assert_allclose(res.normal_forces, r.normal_force, rtol=1e-12)
            assert res.lifted_wheels == ()
