"""Friction circles on gpm and newton (solvers/circles.py): exact, feasible, and the same answer as Clarabel's
cones; a hand-derived KKT case; lifted wheels, load transfer, limits, saturation, random robots."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from allocator import Allocator, installed_backends, load_robot
from allocator.backends import backend_specs
from allocator.criteria import Criterion
from allocator.feasibility import reachable_scale
from allocator.interface import build_problem, circle_backends
from allocator.presets import preset
from allocator.problem import AllocationProblem, Options
from allocator.traction import Contact
from robotgen import random_description
from solvers.gpm import GPMBackend
from solvers.newton import NewtonBackend

pytestmark = pytest.mark.skipif("clarabel" not in installed_backends(), reason="needs clarabel (the reference)")

NULL_SPACE = [("newton", {}), ("gpm", {})]  # gpm: its default, the scaled direction
TORQUE_TOL, OBJECTIVE_TOL = 1e-4, 1e-6  # studies/agreement.py's tolerances


def circle_robot(mu=0.6, h=0.3, desc=None):
    d = copy.deepcopy(desc or preset("paper-4pcw"))
    d["traction"] = dict(d.get("traction", {}), model="circle", mu=mu)
    d["platform"] = dict(d["platform"], com_height=h)
    return load_robot(d)


def excess(res, robot):
    """max over wheels of (||f_i|| - mu N_i) / (mu N_static), <= 1e-9 required (docs/spec.md: inside to 1e-9 rel)."""
    f = np.linalg.norm(res.torques.reshape(-1, 2) / np.column_stack([robot.radius, robot.offset]), axis=1)
    return float(np.max((f - robot.mu * res.normal_forces) / (robot.mu * robot.normal_force)))


def agree(res, ref, robot, F):
    assert res.traction_model == "circle" and res.traction_exact
    assert excess(res, robot) <= 1e-9
    assert np.all(res.torques >= res.lower) and np.all(res.torques <= res.upper)
    assert res.status == ref.status, res.message
    if ref.status == "optimal":
        assert res.converged, res.message
        scale = max(1.0, abs(ref.objective))
        assert abs(res.objective - ref.objective) <= OBJECTIVE_TOL * scale
        assert res.optimality <= 1e-6
        if np.abs(res.torques - ref.torques).max() > TORQUE_TOL:
            # only where the cone's interior point stopped in a flat direction (docs/solvers.md): ours is then
            # the better certified point (lower objective, KKT residual far below the cone's)
            assert res.objective < ref.objective and ref.optimality > 1e3 * max(res.optimality, 1e-12)
    else:
        np.testing.assert_allclose(res.unallocated_wrench, ref.unallocated_wrench,
                                   atol=1e-6 * (1 + np.abs(F).max()))


def cases(seed, count):
    rng = np.random.default_rng(seed)
    for k in range(count):
        scale = [20.0, 120.0, 250.0, 500.0][k % 4]  # inside, near, at and beyond the circles' reach
        yield (rng.uniform(-np.pi, np.pi, 4), rng.normal(size=3) * np.array([scale, scale, 0.2 * scale]),
               rng.normal(size=8) * 2.0)


# --- hand-derived: one wheel with its circle active -----------------------------------------------------------
def hand_problem(F, R, criterion="min_norm"):
    """tau_0 + tau_2 = F_0, tau_1 + tau_3 = F_1, tau_4 = F_2, min sum tau_j^2, wheel (0, 1) in the circle
    ||(tau_0, tau_1)|| <= R (levers 1). Without the circle tau_(0,1) = F_xy / 2. With it active, by symmetry
    x = tau_(0,1) = R F_xy / |F_xy|, and stationarity of the Lagrangian of min |x|^2 + |F_xy - x|^2 s.t.
    c = 1 - |x|^2 / R^2 >= 0, 4 x - 2 F_xy = lambda grad c = -2 lambda x / R^2, gives lambda = R (|F_xy| - 2 R)."""
    m = 5
    C = np.zeros((m, 3))
    C[0, 0] = C[2, 0] = C[1, 1] = C[3, 1] = C[4, 2] = 1.0
    lo, up = -100.0 * np.ones(m), 100.0 * np.ones(m)
    z = np.zeros(m)
    crit = Criterion(criterion, lo, up, z, z, z)
    contact = Contact(np.array([[0, 1]]), np.ones((1, 2)), np.array([R]), np.array([R, 1.0]), np.ones((2, 2)), 1.0)
    return AllocationProblem(C, np.asarray(F, dtype=float), lo, up, z, crit, Options(), contact=contact)


@pytest.mark.parametrize("backend", [NewtonBackend(), GPMBackend()], ids=["newton", "gpm"])
def test_hand_derived_kkt_one_circle_active(backend):
    F, R = np.array([6.0, 8.0, 1.0]), 2.0  # |F_xy| = 10 > 2 R: active, lambda = 2 (10 - 4) = 12
    sol = backend.solve(hand_problem(F, R))
    assert sol.status == "optimal"
    x = R * F[:2] / np.linalg.norm(F[:2])
    np.testing.assert_allclose(sol.torques, [x[0], x[1], F[0] - x[0], F[1] - x[1], F[2]], atol=1e-12)
    assert sol.info["active_circles"] == 1
    np.testing.assert_allclose(sol.info["multipliers"], [R * (np.linalg.norm(F[:2]) - 2 * R)], rtol=1e-10)


@pytest.mark.parametrize("backend", [NewtonBackend(), GPMBackend()], ids=["newton", "gpm"])
def test_hand_derived_circle_inactive(backend):
    F, R = np.array([1.0, 1.0, 1.0]), 2.0  # |F_xy / 2| = 0.71 < R: the box answer, untouched
    sol = backend.solve(hand_problem(F, R))
    np.testing.assert_allclose(sol.torques, [0.5, 0.5, 0.5, 0.5, 1.0], atol=1e-10)
    assert sol.info["circles"] == "box optimum inside every circle"


def test_registry_lists_them_as_exact_circle_solvers():
    specs = backend_specs()
    assert specs["gpm"].circle == specs["newton"].circle == "interior"
    assert {"gpm", "newton"} <= set(circle_backends())


# --- against Clarabel's cones -----------------------------------------------------------------------------
@pytest.mark.parametrize("backend,options", NULL_SPACE)
@pytest.mark.parametrize("criterion", ["energy", "min_norm", "energy_zone"])
def test_paper_robot_against_clarabel(backend, options, criterion):
    r = circle_robot()
    ours, ref = Allocator(r, criterion, backend, **options), Allocator(r, criterion, "clarabel")
    active = 0
    for phi, F, qd in cases(11, 16):
        a, b = ours.step(phi, F, qd), ref.step(phi, F, qd)
        agree(a, b, r, F)
        active += b.status == "optimal" and b.contact_utilisation.max() > 1 - 1e-6
    assert active >= 2  # the circles were active on some steps


@pytest.mark.parametrize("backend,options", NULL_SPACE)
def test_paper_trajectory_sample(backend, options):
    """The paper's trajectory (a sample, warm-started in order) with mu small enough that circles bind."""
    from allocator.trajectory import trajectory_states
    r = circle_robot(mu=0.005)
    st = trajectory_states(load_robot("paper-4pcw"))
    ours, ref = Allocator(r, "energy", backend, **options), Allocator(r, "energy", "clarabel")
    active = 0
    for k in range(0, len(st.steering), 25):
        a = ours.step(st.steering[k], st.wrench[k], st.joint_velocity[k])
        b = ref.step(st.steering[k], st.wrench[k], st.joint_velocity[k])
        agree(a, b, r, st.wrench[k])
        active += b.contact_utilisation.max() > 1 - 1e-6
    assert active >= 1


@pytest.mark.parametrize("backend,options", NULL_SPACE)
@pytest.mark.parametrize("fraction", [0.9, 0.99, 0.999])
def test_near_the_circle_limits(backend, options, fraction):
    """Wrenches at a fraction of the largest the circles allow in their direction (normal forces fixed by an
    explicit acceleration, so scaling the wrench does not move the circles)."""
    r = circle_robot()
    rng = np.random.default_rng(12)
    ours, ref = Allocator(r, "energy", backend, **options), Allocator(r, "energy", "clarabel")
    for _ in range(4):
        phi, F, qd = rng.uniform(-np.pi, np.pi, 4), rng.normal(size=3) * [400.0, 400.0, 60.0], rng.normal(size=8)
        acc = np.array([1.0, -0.5, 0.2])
        p = build_problem(r, phi, F, qd, acceleration=acc)
        alpha, _ = reachable_scale(p.C, p.wrench, p.lower, p.upper, contact=p.contact)
        Fk = fraction * alpha * F
        agree(ours.step(phi, Fk, qd, acceleration=acc), ref.step(phi, Fk, qd, acceleration=acc), r, Fk)


@pytest.mark.parametrize("backend,options", NULL_SPACE)
def test_load_transfer_and_a_lifted_wheel(backend, options):
    r = circle_robot(h=0.3)
    ours, ref = Allocator(r, "energy", backend, **options), Allocator(r, "energy", "clarabel")
    lifted = 0
    for acc in ([0.0, 0.0, 0.0], [2.0, 1.0, 0.0], [-4.0, 2.0, 1.0], [5.0, 5.0, 0.0], [-5.0, -5.0, 0.0]):
        for phi, F, qd in cases(13, 4):
            a, b = ours.step(phi, F, qd, acceleration=acc), ref.step(phi, F, qd, acceleration=acc)
            agree(a, b, r, F)
            assert a.lifted_wheels == b.lifted_wheels
            for w in a.lifted_wheels:
                assert a.torques[2 * w] == 0.0 and a.torques[2 * w + 1] == 0.0
            lifted += bool(a.lifted_wheels)
    assert lifted >= 4


@pytest.mark.parametrize("backend,options", NULL_SPACE)
@pytest.mark.parametrize("mode", ["least_squares", "preserve_direction"])
def test_saturated_same_answer_as_clarabel(backend, options, mode):
    r = circle_robot()
    ours = Allocator(r, "energy", backend, saturation=mode, **options)
    ref = Allocator(r, "energy", "clarabel", saturation=mode)
    saturated = 0
    for phi, F, qd in cases(14, 6):
        a, b = ours.step(phi, 4 * F, qd), ref.step(phi, 4 * F, qd)
        agree(a, b, r, 4 * F)
        saturated += a.status == "saturated"
    assert saturated >= 3


@pytest.mark.parametrize("backend,options", NULL_SPACE)
def test_random_robots_against_clarabel(backend, options):
    rng = np.random.default_rng(15)
    for _ in range(5):
        desc = random_description(rng, int(rng.integers(3, 7)))
        r = circle_robot(mu=float(rng.uniform(0.2, 0.9)), h=float(rng.uniform(0.0, 0.3)), desc=desc)
        ours, ref = Allocator(r, "energy", backend, **options), Allocator(r, "energy", "clarabel")
        for _ in range(6):
            phi = rng.uniform(-np.pi, np.pi, r.n)
            F = rng.normal(size=3) * r.total_mass * np.array([3.0, 3.0, 0.5])
            qd = rng.normal(size=r.m)
            agree(ours.step(phi, F, qd), ref.step(phi, F, qd), r, F)


def test_failed_motor_and_plain_gpm():
    """A failed joint (its wheel's circle becomes a bound on the other joint) and the paper's plain direction
    on the same path (slow, but the active circles' KKT solve makes it exact)."""
    r = circle_robot()
    phi, F = [0.1, 0.2, 0.3, 0.4], [250.0, -120.0, 8.0]
    ref = Allocator(r, "energy", "clarabel", failed_joints=[1]).step(phi, F)
    for be, opts in (("newton", {}), ("gpm", {}), ("gpm", {"preconditioner": "none"})):
        res = Allocator(r, "energy", be, failed_joints=[1], **opts).step(phi, F)
        assert res.torques[1] == 0.0
        agree(res, ref, r, np.asarray(F))
